//! The frame-stream parser on arbitrary bytes: no panic, accepted frames of the configured size.
#![no_main]

use std::time::Duration;

use fisheye_mocap::detect::Frame;
use fisheye_mocap::source::stream::{self, Read};
use libfuzzer_sys::fuzz_target;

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

fuzz_target!(|data: &[u8]| {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
        .expect("runtime");
    let (mut frame, mut scratch) = (Frame::new(), Vec::new());
    let mut r = data;
    rt.block_on(async {
        for _ in 0..8 {
            match stream::read_frame(&mut r, &mut frame, &mut scratch, &Rx).await {
                Ok(Read::Frame(h)) => {
                    assert!(h.camera < 2);
                    assert_eq!((frame.width(), frame.height()), (16, 8));
                }
                Ok(Read::UnknownCamera(_)) => {}
                Ok(Read::End) | Err(_) => break,
            }
        }
    });
});
