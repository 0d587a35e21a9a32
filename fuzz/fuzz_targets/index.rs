//! The index.csv reader on arbitrary text: no panic, entries sorted by capture time.
#![no_main]

use fisheye_mocap::source::sequence::parse_index;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let p = std::path::Path::new("/rec/index.csv");
    if let Ok(e) = parse_index(text, std::path::Path::new("/rec"), p) {
        assert!(e.windows(2).all(|w| w[0].timestamp_us <= w[1].timestamp_us));
    }
});
