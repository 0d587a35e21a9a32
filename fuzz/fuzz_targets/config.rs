//! The config loader on arbitrary text: no panic; an error is one line naming the file; an
//! accepted config builds its cameras and fuser.
#![no_main]

use fisheye_mocap::config::Config;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match Config::parse(text, std::path::Path::new("lab.toml")) {
        Ok(cfg) => {
            for i in 0..cfg.cameras.len() {
                assert!(
                    cfg.camera_at_start(i).is_ok(),
                    "camera {i} of an accepted config"
                );
            }
            let setup = cfg
                .pipeline_setup()
                .expect("the stages of an accepted config");
            let _ = fisheye_mocap::pipeline::CameraStage::all(&setup);
            let _ = fisheye_mocap::pipeline::Fuser::new(&setup);
        }
        Err(e) => {
            let e = e.to_string();
            assert!(e.starts_with("lab.toml"), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }
});
