//! The fusion node's receive path for camera nodes' messages on arbitrary bytes (issue 29):
//! the key, the arrival time and the message all from the input, through
//! `daemon::receive_remote` with the fixture's two cameras as camera nodes; no panic, and
//! whatever is fused has finite rays and a capture time within the window of its arrival.
#![no_main]

use std::path::Path;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::{Mutex, OnceLock};

use fisheye_mocap::config::Config;
use fisheye_mocap::daemon::{receive_remote, DaemonStats, RemoteReceiver, RemoteStatus};
use fisheye_mocap::fusion::Observation;
use fisheye_mocap::net::TimeBase;
use fisheye_mocap::pipeline::CameraStage;
use libfuzzer_sys::fuzz_target;

struct State {
    stages: Vec<(String, Mutex<CameraStage>)>,
    stats: DaemonStats,
    tx: SyncSender<Observation>,
    rx: Mutex<Receiver<Observation>>,
}

const NOW: u64 = 100_000_000_000;

fn state() -> &'static State {
    static S: OnceLock<State> = OnceLock::new();
    S.get_or_init(|| {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/replay-paper");
        let text = std::fs::read_to_string(dir.join("daemon.toml"))
            .expect("the fixture's config")
            .replace("name = \"cam1\"", "name = \"cam1\"\nsource = \"zenoh\"")
            .replace("name = \"cam2\"", "name = \"cam2\"\nsource = \"zenoh\"")
            + "\n[zenoh]\nrig = \"lab\"\nlisten = [\"tcp/127.0.0.1:7447\"]\n";
        let cfg = Config::parse(&text, Path::new("remote.toml")).expect("config");
        let setup = cfg.pipeline_setup().expect("setup");
        let stages: Vec<(String, Mutex<CameraStage>)> = CameraStage::all(&setup)
            .into_iter()
            .map(|s| (s.name.clone(), Mutex::new(s)))
            .collect();
        let stats = DaemonStats::default();
        *stats.remote.lock().expect("lock") = stages
            .iter()
            .enumerate()
            .map(|(i, (name, _))| RemoteStatus {
                camera: i,
                name: name.clone(),
                alive: true,
                in_sync: true,
                in_sync_at_us: NOW,
                ..RemoteStatus::default()
            })
            .collect();
        let (tx, rx) = sync_channel(1024);
        State {
            stages,
            stats,
            tx,
            rx: Mutex::new(rx),
        }
    })
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 10 {
        return;
    }
    let s = state();
    let key = match data[0] % 5 {
        0 => "fisheye-mocap/lab/cam1/blobs",
        1 => "fisheye-mocap/lab/cam2/blobs",
        2 => "fisheye-mocap/lab/cam3/blobs",
        3 => "fisheye-mocap/other/cam1/blobs",
        _ => "fisheye-mocap/lab",
    };
    let time_base = if data[1] % 2 == 0 {
        TimeBase::Shared
    } else {
        TimeBase::Source
    };
    let late = u64::from_le_bytes(data[2..10].try_into().unwrap_or_default()) % 10_000_000;
    let rx = RemoteReceiver {
        rig: "lab",
        time_base,
        max_offset_us: 2_000.0,
        stages: &s.stages,
        obs: &s.tx,
        stats: &s.stats,
        hub: None,
    };
    let arrival = NOW + late;
    receive_remote(&rx, key, &data[10..], arrival);
    let Ok(out) = s.rx.lock() else { return };
    while let Ok(o) = out.try_recv() {
        for r in o.ray.iter().chain(o.lights.iter()) {
            assert!(r.origin.0.iter().chain(r.dir.as_vector().iter()).all(|x| x.is_finite()));
        }
        if time_base == TimeBase::Shared {
            assert!(o.capture_us + 1_000_000 >= arrival && o.capture_us <= arrival + 3_000);
        }
    }
});
