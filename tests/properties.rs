//! Property tests of everything that reads outside input: the frame-stream parser, the config
//! loader, the `index.csv` reader and the MAVLink input path. Each takes 100 000 generated
//! inputs (`PROPTEST_CASES` overrides) and must never panic; what it accepts must be within the
//! limits it promises.

use std::path::Path;
use std::time::Duration;

use fisheye_mocap::config::Config;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::link::task::{on_message, ReaderState};
use fisheye_mocap::link::LinkStats;
use fisheye_mocap::source::sequence::parse_index;
use fisheye_mocap::source::stream::{self, Header, PixelFormat, Read};
use proptest::prelude::*;

mod common;

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000)
}

/// Cameras 0 and 1 at 16 x 8.
struct Rx;
impl stream::Receiver for Rx {
    fn size_of(&self, camera: u32) -> Option<(u32, u32)> {
        (camera < 2).then_some((16, 8))
    }
    fn frame_timeout(&self) -> Duration {
        Duration::from_millis(100)
    }
    fn idle_timeout(&self) -> Duration {
        Duration::from_millis(100)
    }
}

/// A valid header, the seed of mutated ones.
fn valid(camera: u32, format: PixelFormat) -> Vec<u8> {
    let h = Header {
        format,
        camera,
        width: 16,
        height: 8,
        seq: 1,
        timestamp_us: 2,
        payload_len: 16 * 8 * format.bytes_per_pixel() as u32,
    };
    let mut b = h.encode().to_vec();
    b.extend(std::iter::repeat_n(7u8, h.payload_len as usize));
    b
}

fn stream_input() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        // Noise.
        proptest::collection::vec(any::<u8>(), 0..200),
        // Valid frames with a few bytes changed and the tail cut anywhere.
        (
            0u32..4,
            0usize..3,
            proptest::collection::vec((0usize..600, any::<u8>()), 0..4),
            0usize..700,
        )
            .prop_map(|(camera, f, edits, cut)| {
                let format = [PixelFormat::Grey8, PixelFormat::Rgb8, PixelFormat::Yuyv][f];
                let mut b = valid(camera, format);
                b.extend(valid(camera, format));
                for (i, v) in edits {
                    let n = b.len();
                    b[i % n] = v;
                }
                b.truncate(cut.max(1));
                b
            }),
    ]
}

#[test]
fn the_frame_stream_parser_never_panics_and_keeps_its_promises() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
        .unwrap();
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: cases(),
        ..ProptestConfig::default()
    });
    runner
        .run(&stream_input(), |bytes| {
            let (mut frame, mut scratch) = (Frame::new(), Vec::new());
            let mut r = bytes.as_slice();
            rt.block_on(async {
                for _ in 0..4 {
                    match stream::read_frame(&mut r, &mut frame, &mut scratch, &Rx).await {
                        Ok(Read::Frame(h)) => {
                            // Accepted: the configured size, the header's camera, no more
                            // buffer than one configured frame.
                            prop_assert!(h.camera < 2);
                            prop_assert_eq!((frame.width(), frame.height()), (16, 8));
                            prop_assert!(scratch.len() <= 16 * 8 * 3);
                        }
                        Ok(Read::UnknownCamera(h)) => prop_assert!(h.camera >= 2),
                        Ok(Read::End) | Err(_) => break,
                    }
                }
                Ok(())
            })
        })
        .unwrap();
}

#[test]
fn the_config_loader_never_panics_and_errors_are_one_line_naming_the_file() {
    let good = common::daemon::config_text("127.0.0.1:0", "udpout:127.0.0.1:14550", "");
    let numbers: Vec<(usize, usize)> = {
        // Byte ranges of the numbers in the text: the places a user's typo lands.
        let b = good.as_bytes();
        let mut v = Vec::new();
        let mut i = 0;
        while i < b.len() {
            if b[i].is_ascii_digit()
                || (b[i] == b'-' && i + 1 < b.len() && b[i + 1].is_ascii_digit())
            {
                let s = i;
                i += 1;
                while i < b.len() && (b[i].is_ascii_digit() || b[i] == b'.' || b[i] == b'e') {
                    i += 1;
                }
                v.push((s, i));
            } else {
                i += 1;
            }
        }
        v
    };
    let values = prop_oneof![
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("1e308".to_string()),
        Just("18446744073709551615".to_string()),
        Just("\"x\"".to_string()),
        Just("[]".to_string()),
        Just("{}".to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
    ];
    let edits = proptest::collection::vec((0..numbers.len(), values), 1..4);
    let extra = prop_oneof![
        Just(String::new()),
        Just("\n[tracker]\ncoast_frames = 4294967295\n".to_string()),
        Just("\n[detector]\nmax_area = 0\n".to_string()),
        Just("\n[fusion]\ngroup_timeout_us = 0\n".to_string()),
        Just("\n[stream]\nidle_timeout_s = 0\n".to_string()),
        proptest::string::string_regex("[a-z_\\[\\]=\" 0-9.\n]{0,40}").unwrap(),
    ];
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: cases(),
        ..ProptestConfig::default()
    });
    runner
        .run(&(edits, extra), |(edits, extra)| {
            let mut text = good.clone();
            let mut edits = edits;
            edits.sort_by_key(|e| std::cmp::Reverse(e.0));
            edits.dedup_by_key(|e| e.0);
            for (k, v) in edits {
                let (s, e) = numbers[k];
                text.replace_range(s..e, &v);
            }
            text.push_str(&extra);
            match Config::parse(&text, Path::new("lab.toml")) {
                Ok(cfg) => {
                    // Accepted: every camera builds, and the fuser and link can be made from it.
                    prop_assert!(cfg.cameras().is_ok());
                    let setup = cfg.pipeline_setup();
                    prop_assert!(setup.is_ok(), "{:?}", setup.err());
                    if let Ok(setup) = setup {
                        let _ = fisheye_mocap::pipeline::CameraStage::all(&setup);
                        let _ = fisheye_mocap::pipeline::Fuser::new(&setup);
                    }
                }
                Err(e) => {
                    let e = e.to_string();
                    prop_assert!(e.starts_with("lab.toml"), "{}", e);
                    prop_assert!(!e.contains('\n'), "{}", e);
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn the_index_reader_never_panics() {
    let line = prop_oneof![
        proptest::string::string_regex("[0-9a-z,./ #-]{0,40}").unwrap(),
        (
            any::<u64>(),
            any::<u64>(),
            any::<u64>(),
            "[a-z0-9/._]{0,12}"
        )
            .prop_map(|(c, s, t, f)| format!("{c},{s},{t},{f}")),
        (any::<u32>(), any::<u64>(), any::<u64>())
            .prop_map(|(c, s, t)| format!("{c},{s},{t},cam0/0001.png")),
    ];
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: cases(),
        ..ProptestConfig::default()
    });
    runner
        .run(&proptest::collection::vec(line, 0..6), |lines| {
            let text = lines.join("\n");
            match parse_index(&text, Path::new("/rec"), Path::new("/rec/index.csv")) {
                Ok(entries) => {
                    prop_assert!(entries
                        .windows(2)
                        .all(|w| w[0].timestamp_us <= w[1].timestamp_us));
                }
                Err(e) => prop_assert!(e.to_string().starts_with("/rec/index.csv:")),
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn the_mavlink_input_path_never_panics_and_keeps_only_finite_attitudes() {
    use mavlink::dialects::common::{MavMessage, ATTITUDE_DATA, TIMESYNC_DATA};
    // Bytes as a link delivers them: noise, or real messages with random fields and flips.
    let msg = prop_oneof![
        (any::<f32>(), any::<f32>(), any::<f32>()).prop_map(|(roll, pitch, yaw)| {
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                roll,
                pitch,
                yaw,
                ..Default::default()
            })
        }),
        (any::<i64>(), any::<i64>()).prop_map(|(tc1, ts1)| MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1,
            ts1,
            ..Default::default()
        })),
        Just(MavMessage::HEARTBEAT(Default::default())),
    ];
    let input = (
        proptest::collection::vec((msg, 0u32..3), 0..6),
        proptest::collection::vec((0usize..400, any::<u8>()), 0..3),
        proptest::collection::vec(any::<u8>(), 0..64),
        any::<u64>(),
        any::<i64>(),
    );
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: cases(),
        ..ProptestConfig::default()
    });
    runner
        .run(&input, |(msgs, flips, noise, now_us, now_ns)| {
            let mut bytes = Vec::new();
            for (m, sys) in &msgs {
                let h = mavlink::MavHeader {
                    system_id: *sys,
                    component_id: 1,
                    sequence: 0,
                };
                mavlink::write_v2_msg(&mut bytes, h, m).unwrap();
            }
            bytes.extend(noise);
            for (i, v) in flips {
                if !bytes.is_empty() {
                    let n = bytes.len();
                    bytes[i % n] = v;
                }
            }
            let stats = LinkStats::default();
            let mut state = ReaderState::default();
            let mut r = mavlink::MavlinkReader::new(bytes.as_slice());
            for _ in 0..32 {
                let Ok((hdr, m)) = r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) else {
                    break;
                };
                if let Some((_, reply)) =
                    on_message(&mut state, &stats, 1, 1, 197, &hdr, &m, now_us, now_ns)
                {
                    prop_assert!(matches!(reply, MavMessage::TIMESYNC(_)));
                }
            }
            if let Some((a, _)) = *stats.attitude.lock().unwrap() {
                prop_assert!(a.is_finite());
            }
            Ok(())
        })
        .unwrap();
}

// ------------------------------------------------------------------------------------------
// Camera nodes' messages (issue 29): the fusion node's receive path.

/// Any u64 capture time from the wire, shifted by any offset, saturates instead of wrapping or
/// panicking (a time of 2^63 or more overflowed `as i64 - offset` in Zenoh's callback).
#[test]
fn a_shared_time_of_any_u64_maps_without_overflow() {
    use fisheye_mocap::net::{from_shared, shift_us, to_shared};
    let cfg = ProptestConfig::with_cases(cases());
    proptest!(cfg, |(t in any::<u64>(), by in any::<i64>())| {
        let want = (i128::from(t) + i128::from(by)).clamp(0, i128::from(u64::MAX));
        prop_assert_eq!(i128::from(shift_us(t, by)), want);
        // The real offset of this host, both ways.
        let _ = from_shared(t);
        let _ = to_shared(t);
    });
    for t in [
        0,
        1,
        i64::MAX as u64,
        i64::MAX as u64 + 1,
        u64::MAX - 1,
        u64::MAX,
    ] {
        let _ = from_shared(t);
        assert_eq!(shift_us(t, i64::MIN).min(t), shift_us(t, i64::MIN));
        assert_eq!(shift_us(t, i64::MAX).max(t), shift_us(t, i64::MAX));
    }
}

/// The fixture's two cameras as camera nodes' (`source = "zenoh"`, rig "lab").
fn remote_config() -> Config {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/replay-paper/daemon.toml"),
    )
    .unwrap()
    .replace("name = \"cam1\"", "name = \"cam1\"\nsource = \"zenoh\"")
    .replace("name = \"cam2\"", "name = \"cam2\"\nsource = \"zenoh\"")
        + "\n[zenoh]\nrig = \"lab\"\nlisten = [\"tcp/127.0.0.1:7447\"]\n";
    Config::parse(&text, Path::new("remote.toml")).unwrap()
}

/// A message of camera `id` as a node would send it, for the property test to bend.
fn node_message(id: u32, time_base: u8, capture_us: u64, u: f64, v: f64, n: usize) -> Vec<u8> {
    use fisheye_mocap::geometry::Pixel;
    use fisheye_mocap::net::{wire, TimeBase};
    use fisheye_mocap::pipeline::{DetectedBlob, Detections, TrackStatus};
    let d = Detections {
        camera_id: id,
        seq: 1,
        capture_us,
        status: TrackStatus::Tracked,
        blobs: (0..n)
            .map(|k| DetectedBlob::isotropic(Pixel::new(u + k as f64, v), 0.05, 900.0, 12))
            .collect(),
        candidates: 1,
        static_lights_seen: 0,
        detect_us: 40,
    };
    let base = if time_base % 2 == 0 {
        TimeBase::Shared
    } else {
        TimeBase::Source
    };
    wire::encode(base, &d, capture_us)
}

#[test]
fn a_camera_nodes_messages_never_panic_and_only_checked_ones_are_fused() {
    use fisheye_mocap::daemon::{receive_remote, DaemonStats, RemoteReceiver, RemoteStatus};
    use fisheye_mocap::net::TimeBase;
    use fisheye_mocap::pipeline::CameraStage;
    use std::sync::Mutex;
    let cfg = remote_config();
    let setup = cfg.pipeline_setup().unwrap();
    let stages: Vec<(String, Mutex<CameraStage>)> = CameraStage::all(&setup)
        .into_iter()
        .map(|s| (s.name.clone(), Mutex::new(s)))
        .collect();
    let now = 100_000_000_000u64;
    let stats = DaemonStats::default();
    *stats.remote.lock().unwrap() = stages
        .iter()
        .enumerate()
        .map(|(i, (name, _))| RemoteStatus {
            camera: i,
            name: name.clone(),
            alive: true,
            in_sync: true,
            in_sync_at_us: now,
            ..RemoteStatus::default()
        })
        .collect();
    let (tx, rx) = std::sync::mpsc::sync_channel(1 << 20);
    let receiver = RemoteReceiver {
        rig: "lab",
        time_base: TimeBase::Shared,
        max_offset_us: 2_000.0,
        stages: &stages,
        obs: &tx,
        stats: &stats,
        hub: None,
    };
    let shared_now = fisheye_mocap::net::to_shared(now);
    let message = prop_oneof![
        // Noise.
        proptest::collection::vec(any::<u8>(), 0..700),
        // Well-formed, with any camera id, time base, capture time, place and count.
        (
            0u32..4,
            any::<u8>(),
            prop_oneof![
                Just(shared_now),
                (0u64..4_000_000).prop_map(move |d| shared_now.saturating_sub(2_000_000) + d),
                any::<u64>()
            ],
            -1e6f64..1e6,
            -1e6f64..1e6,
            0usize..14
        )
            .prop_map(|(id, tb, t, u, v, n)| node_message(id, tb, t, u, v, n)),
        // Well-formed with bytes changed.
        (
            0u32..2,
            proptest::collection::vec((0usize..700, any::<u8>()), 1..8)
        )
            .prop_map(move |(id, flips)| {
                let mut b = node_message(id, 0, shared_now, 400.0, 400.0, 2);
                let n = b.len().max(1);
                for (i, x) in flips {
                    if let Some(slot) = b.get_mut(i % n) {
                        *slot = x;
                    }
                }
                b
            }),
    ];
    let key = prop_oneof![
        Just("fisheye-mocap/lab/cam1/blobs".to_string()),
        Just("fisheye-mocap/lab/cam2/blobs".to_string()),
        Just("fisheye-mocap/lab/cam9/blobs".to_string()),
        Just("fisheye-mocap/other/cam1/blobs".to_string()),
        "\\PC{0,40}",
    ];
    let cfg = ProptestConfig::with_cases(cases());
    proptest!(cfg, |(k in key, m in message, late in 0u64..8_000_000)| {
        receive_remote(&receiver, &k, &m, now + late);
    });
    // Whatever was fused: finite rays, and only in the fusion node's own time base (a
    // "source" message is refused, never fused at the time it claims).
    let mut fused = 0;
    while let Ok(o) = rx.try_recv() {
        fused += 1;
        for r in o.ray.iter().chain(o.lights.iter()) {
            assert!(r
                .origin
                .0
                .iter()
                .chain(r.dir.as_vector().iter())
                .all(|x| x.is_finite()));
        }
        assert!(
            o.capture_us <= now + 8_000_000 + 3_000,
            "a capture time from the future"
        );
        assert!(
            o.capture_us + 1_000_000 >= now,
            "a capture time over 1 s old"
        );
    }
    let remote = stats.remote.lock().unwrap();
    let sum = |f: fn(&RemoteStatus) -> u64| remote.iter().map(f).sum::<u64>();
    eprintln!(
        "fused {fused}; refused: time base {}, capture time {}, out of sync {}; bad {}",
        sum(|r| r.refused_time_base),
        sum(|r| r.refused_capture_time),
        sum(|r| r.refused_out_of_sync),
        sum(|r| r.bad)
    );
    assert!(sum(|r| r.refused_time_base) > 0);
    assert!(sum(|r| r.refused_capture_time) > 0);
    assert!(sum(|r| r.bad) > 0);
    assert!(
        sum(|r| r.refused_out_of_sync) > 0,
        "after 6 s without a measurement"
    );
}
