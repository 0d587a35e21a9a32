//! The MAVLink input path on arbitrary bytes: parsed by the crate, handled by the daemon's
//! reader (`on_message`); no panic, only finite attitudes kept, only TIMESYNC answered.
#![no_main]

use fisheye_mocap::link::task::{on_message, ReaderState};
use fisheye_mocap::link::LinkStats;
use libfuzzer_sys::fuzz_target;
use mavlink::dialects::common::MavMessage;

fuzz_target!(|data: &[u8]| {
    if data.len() < 16 {
        return;
    }
    let now_us = u64::from_le_bytes(data[..8].try_into().unwrap_or_default());
    let now_ns = i64::from_le_bytes(data[8..16].try_into().unwrap_or_default());
    let stats = LinkStats::default();
    let mut state = ReaderState::default();
    let mut r = mavlink::MavlinkReader::new(&data[16..]);
    for _ in 0..64 {
        let Ok((hdr, m)) = r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) else {
            break;
        };
        if let Some((_, reply)) =
            on_message(&mut state, &stats, 1, 1, 197, &hdr, &m, now_us, now_ns)
        {
            assert!(matches!(reply, MavMessage::TIMESYNC(_)));
        }
    }
    let kept = *stats.attitude.lock().expect("lock");
    if let Some((a, _)) = kept {
        assert!(a.is_finite());
    }
});
