//! Cameras on several hosts (issue 16), as separate processes on loopback: camera nodes
//! (`fisheye-mocap camera-node --replay`) each play their camera of a recorded flight at the
//! recorded pace, a fusion node (`fisheye-mocap run --dry-run --estimates`) fuses what they
//! publish over Zenoh. Checked against the single-process `replay` of the same recording, a
//! node killed and restarted mid-flight, and mutual TLS refusing a node whose certificate the
//! rig's CA did not sign; and the harness's lockstep closed loop with its cameras in camera-node
//! processes (`fisheye-mocap-sitl run --distributed`).
//!
//! The flight is recorded once per run with the SITL harness (the paper scenario, true lenses,
//! 4 s). The tests take turns (one lock): each plays in real time, and a starved process would
//! change what is measured.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use fisheye_mocap::config::Config;

/// The flight's length, seconds.
const FLIGHT_S: f64 = 4.0;

static TURN: Mutex<()> = Mutex::new(());

fn daemon() -> &'static str {
    env!("CARGO_BIN_EXE_fisheye-mocap")
}

/// The recorded flight (its directory: index.csv, the frames, daemon.toml, truth.csv).
fn flight() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let sc = fisheye_mocap_sitl::scenario::Scenario::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/sitl/scenarios/paper.toml"
        )))
        .unwrap();
        let lenses = fisheye_mocap_sitl::measure::true_lenses(&sc);
        let setup = fisheye_mocap_sitl::measure::prepare(&sc, &lenses).unwrap();
        let dir = tempfile::tempdir().unwrap();
        fisheye_mocap_sitl::record::record(&sc, dir.path(), Some(FLIGHT_S), &lenses, &setup)
            .unwrap();
        dir
    })
    .path()
}

/// The recording's daemon config with every camera on a camera node and `zenoh` (a TOML table's
/// body) as `[zenoh]`; no frame stream port of its own.
fn config(dir: &Path, name: &str, zenoh: &str) -> PathBuf {
    let text = std::fs::read_to_string(flight().join("daemon.toml")).unwrap();
    let mut doc: toml_edit::DocumentMut = text.parse().unwrap();
    for c in doc["cameras"].as_array_of_tables_mut().unwrap().iter_mut() {
        c["source"] = toml_edit::value("zenoh");
    }
    doc["stream"]["listen"] = toml_edit::value("127.0.0.1:0");
    let path = dir.join(name);
    std::fs::write(&path, format!("{doc}\n[zenoh]\n{zenoh}\n")).unwrap();
    Config::load(&path).unwrap_or_else(|e| panic!("{e}"));
    path
}

/// A process killed when dropped, its output in a log file.
struct Proc {
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn start(args: &[&str], log: PathBuf) -> Proc {
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new(daemon())
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(out)
            .spawn()
            .unwrap();
        Proc { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits until the log contains `what`.
    fn wait_for(&self, what: &str, within: Duration) {
        let t = Instant::now();
        while !self.log().contains(what) {
            assert!(
                t.elapsed() < within,
                "{what:?} not in {} within {within:?}:\n{}",
                self.log.display(),
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for the process to end by itself; its exit status.
    fn wait(&mut self, within: Duration) -> std::process::ExitStatus {
        let t = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(t.elapsed() < within, "{} still running", self.log.display());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn signal(&mut self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// SIGTERM, then waits for a clean exit.
    fn stop(&mut self) {
        self.signal(libc::SIGTERM);
        let s = self.wait(Duration::from_secs(10));
        assert!(s.success(), "{}: {s}\n{}", self.log.display(), self.log());
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The fusion node on `cfg`, writing its estimates to `csv`, once its session is up.
fn fusion(cfg: &Path, csv: &Path, log: PathBuf) -> Proc {
    let p = Proc::start(
        &[
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--dry-run",
            "--status-every",
            "1",
            "--estimates",
            csv.to_str().unwrap(),
        ],
        log,
    );
    p.wait_for("frame stream listening", Duration::from_secs(20));
    p
}

/// A camera node playing `camera` of the flight from `start_ms` (CLOCK_REALTIME).
fn node(cfg: &Path, camera: &str, start_ms: u64, log: PathBuf) -> Proc {
    Proc::start(
        &[
            "camera-node",
            "--config",
            cfg.to_str().unwrap(),
            "--camera",
            camera,
            "--replay",
            flight().to_str().unwrap(),
            "--start-at-unix-ms",
            &start_ms.to_string(),
        ],
        log,
    )
}

/// A log line without its terminal colours.
/// Waits for every camera node to finish its flight (each must succeed), lets the fusion node
/// take their last messages, and stops it.
fn finish(nodes: &mut [Proc], fusion: &mut Proc) {
    for n in nodes.iter_mut() {
        let s = n.wait(Duration::from_secs(60));
        assert!(s.success(), "{}", n.log());
    }
    std::thread::sleep(Duration::from_millis(500));
    fusion.stop();
}

fn plain(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // CSI: ESC [ parameters, then one final byte in '@'..='~'.
            for d in chars.by_ref() {
                if ('@'..='~').contains(&d) && d != '[' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64
}

/// (capture_us, position) of every row of an estimates CSV.
fn rows(csv: &Path) -> Vec<(u64, [f64; 3])> {
    std::fs::read_to_string(csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let v = |i: usize| f[i].parse::<f64>().unwrap();
            (f[0].parse().unwrap(), [v(1), v(2), v(3)])
        })
        .collect()
}

/// The light's true position at each capture time.
fn truth() -> Vec<(u64, [f64; 3])> {
    std::fs::read_to_string(flight().join("truth.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            (f[0] as u64, [f[4], f[5], f[6]])
        })
        .collect()
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn cameras() -> Vec<String> {
    Config::load(&flight().join("daemon.toml"))
        .unwrap()
        .cameras
        .iter()
        .map(|c| c.name.clone())
        .collect()
}

#[test]
fn two_camera_nodes_and_a_fusion_node_give_the_single_process_estimates() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let port = common::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cfg = config(
        tmp.path(),
        "rig.toml",
        &format!("rig = \"equal\"\nlisten = [\"{endpoint}\"]\nconnect = [\"{endpoint}\"]\ntime_base = \"source\""),
    );
    // `fisheye-mocap check` says where the frames come from and what the session is.
    let text = Config::load(&cfg).unwrap().describe();
    for c in cameras() {
        let line = format!("a camera node over Zenoh (key fisheye-mocap/equal/{c}/blobs)");
        assert!(text.contains(&line), "{text}");
    }
    assert!(!text.contains("frames from frame stream"), "{text}");
    assert!(
        text.contains(&format!(
            "zenoh: rig equal, listen {endpoint}, connect {endpoint}, time base source"
        )),
        "{text}"
    );
    // The single process.
    let single = tmp.path().join("single.csv");
    let s = fisheye_mocap::replay::replay(&Config::load(&cfg).unwrap(), flight(), &single).unwrap();
    assert!(s.estimates as f64 >= 0.9 * FLIGHT_S * 30.0, "{s:?}");
    // Three processes.
    let csv = tmp.path().join("distributed.csv");
    let mut f = fusion(&cfg, &csv, tmp.path().join("fusion.log"));
    let start = now_ms() + 1500;
    let mut nodes: Vec<Proc> = cameras()
        .iter()
        .map(|c| node(&cfg, c, start, tmp.path().join(format!("{c}.log"))))
        .collect();
    finish(&mut nodes, &mut f);
    let (a, b) = (rows(&single), rows(&csv));
    assert_eq!(
        a.len(),
        b.len(),
        "single process {} estimates, distributed {}\n{}",
        a.len(),
        b.len(),
        f.log()
    );
    let mut worst: f64 = 0.0;
    for ((ta, pa), (tb, pb)) in a.iter().zip(&b) {
        assert_eq!(ta, tb);
        worst = worst.max(distance(pa, pb));
    }
    eprintln!(
        "{} estimates, the same capture times, positions at most {worst:e} m apart",
        a.len()
    );
    assert!(worst <= 1e-9, "{worst} m");
}

#[test]
fn a_camera_node_that_dies_and_comes_back_is_dropped_and_taken_back() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", common::free_port());
    let cfg = config(
        tmp.path(),
        "rig.toml",
        &format!("rig = \"restart\"\nlisten = [\"{endpoint}\"]\nconnect = [\"{endpoint}\"]\ntime_base = \"source\""),
    );
    let csv = tmp.path().join("estimates.csv");
    let mut f = fusion(&cfg, &csv, tmp.path().join("fusion.log"));
    let cams = cameras();
    let start = now_ms() + 1500;
    let mut first = node(&cfg, &cams[0], start, tmp.path().join("first.log"));
    let mut other = node(&cfg, &cams[1], start, tmp.path().join("other.log"));
    // Killed 1.5 s into the flight (no goodbye), started again at 2.5 s: it joins where the
    // flight is.
    // How long until `s` seconds into the flight. (It was `start + s - min(now, start)`: once
    // starting the nodes took longer than 1.5 s on a loaded machine, that waited `s` from
    // *now*, the kill came late and the node's last frames fell into the window below.)
    let at = |s: f64| Duration::from_millis((start + (s * 1e3) as u64).saturating_sub(now_ms()));
    std::thread::sleep(at(1.5));
    first.signal(libc::SIGKILL);
    let _ = first.wait(Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(
        (start + 2500).saturating_sub(now_ms()),
    ));
    let mut again = node(&cfg, &cams[0], start, tmp.path().join("again.log"));
    assert!(
        again.wait(Duration::from_secs(30)).success(),
        "{}",
        again.log()
    );
    assert!(other.wait(Duration::from_secs(30)).success());
    std::thread::sleep(Duration::from_millis(300));
    f.stop();
    let log = f.log();
    let ups = log.matches("camera node up").count();
    assert!(
        log.contains("camera node gone: its camera is dropped") && ups >= 3,
        "{ups} nodes up\n{log}"
    );
    let est = rows(&csv);
    let truth = truth();
    let in_window = |a: f64, b: f64| {
        est.iter()
            .filter(|(t, _)| (a * 1e6..b * 1e6).contains(&(*t as f64)))
            .collect::<Vec<_>>()
    };
    let (before, gap, after) = (
        in_window(0.2, 1.4),
        in_window(1.7, 2.4),
        in_window(2.9, FLIGHT_S),
    );
    eprintln!(
        "estimates: {} in 0.2-1.4 s, {} in 1.7-2.4 s (one camera), {} in 2.9-{FLIGHT_S} s",
        before.len(),
        gap.len(),
        after.len()
    );
    assert!(before.len() >= 30, "{}", before.len());
    assert_eq!(gap.len(), 0, "estimates from one camera");
    assert!(after.len() >= 25, "taken back: {}\n{log}", after.len());
    for (t, p) in after {
        let (_, want) = truth.iter().find(|(tt, _)| tt == t).unwrap();
        assert!(
            distance(p, want) < 3e-3,
            "at {t} us: {} m",
            distance(p, want)
        );
    }
}

/// `openssl` making a CA and certificates signed by it, valid for 127.0.0.1.
struct Pki<'a> {
    dir: &'a Path,
}

impl Pki<'_> {
    fn run(&self, args: &[&str]) {
        let out = Command::new("openssl")
            .args(args)
            .current_dir(self.dir)
            .output()
            .expect("openssl runs");
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn ca(&self, name: &str) {
        self.run(&[
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-keyout",
            &format!("{name}.key"),
            "-out",
            &format!("{name}.pem"),
            "-days",
            "2",
            "-subj",
            &format!("/CN={name}"),
        ]);
    }

    /// A host certificate `name` signed by `ca`.
    fn host(&self, name: &str, ca: &str) {
        self.run(&[
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-keyout",
            &format!("{name}.key"),
            "-out",
            &format!("{name}.csr"),
            "-subj",
            &format!("/CN={name}"),
        ]);
        std::fs::write(
            self.dir.join(format!("{name}.ext")),
            "subjectAltName=IP:127.0.0.1,DNS:localhost\n",
        )
        .unwrap();
        self.run(&[
            "x509",
            "-req",
            "-in",
            &format!("{name}.csr"),
            "-CA",
            &format!("{ca}.pem"),
            "-CAkey",
            &format!("{ca}.key"),
            "-CAcreateserial",
            "-out",
            &format!("{name}.pem"),
            "-days",
            "2",
            "-extfile",
            &format!("{name}.ext"),
        ]);
    }
}

/// A directory with the rig's CA (`rig-ca`) and a certificate of it for each of `hosts`;
/// `None`, saying so, without openssl (CI installs it, .ci/run; a machine without it cannot
/// make the certificates).
fn rig_pki(hosts: &[&str]) -> Option<tempfile::TempDir> {
    if Command::new("openssl").arg("version").output().is_err() {
        eprintln!("SKIPPED: no openssl to make the rig's certificates with");
        return None;
    }
    let tmp = tempfile::tempdir().unwrap();
    let pki = Pki { dir: tmp.path() };
    pki.ca("rig-ca");
    for host in hosts {
        pki.host(host, "rig-ca");
    }
    Some(tmp)
}

fn tls(dir: &Path, host: &str) -> String {
    format!(
        "[zenoh.tls]\nca = \"{d}/rig-ca.pem\"\ncertificate = \"{d}/{host}.pem\"\nprivate_key = \"{d}/{host}.key\"",
        d = dir.display()
    )
}

#[test]
fn over_tls_a_node_without_a_certificate_of_the_rig_is_refused() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let Some(tmp) = rig_pki(&["fusion", "node"]) else {
        return;
    };
    let pki = Pki { dir: tmp.path() };
    pki.ca("rogue-ca");
    pki.host("rogue", "rogue-ca");
    let endpoint = format!("tls/127.0.0.1:{}", common::free_port());
    let zenoh = |host: &str| {
        format!(
            "rig = \"tls\"\nlisten = [\"{endpoint}\"]\nconnect = [\"{endpoint}\"]\ntime_base = \"source\"\n{}",
            tls(tmp.path(), host)
        )
    };
    let fusion_cfg = config(tmp.path(), "fusion.toml", &zenoh("fusion"));
    let node_cfg = config(tmp.path(), "node.toml", &zenoh("node"));
    // The rogue knows the rig's CA (a CA certificate is public) but has no certificate signed by
    // it; another tries plain TCP on the TLS port.
    let rogue_cfg = config(tmp.path(), "rogue.toml", &zenoh("rogue"));
    let plain = tmp.path().join("plain.toml");
    std::fs::write(
        &plain,
        std::fs::read_to_string(&rogue_cfg)
            .unwrap()
            .replace("tls/127.0.0.1", "tcp/127.0.0.1"),
    )
    .unwrap();
    let csv = tmp.path().join("estimates.csv");
    let mut f = fusion(&fusion_cfg, &csv, tmp.path().join("fusion.log"));
    let cams = cameras();
    // Both cameras from nodes without credentials: nothing may come of them.
    let start = now_ms() + 1500;
    let mut rogues = vec![
        node(&rogue_cfg, &cams[0], start, tmp.path().join("rogue0.log")),
        node(&plain, &cams[1], start, tmp.path().join("rogue1.log")),
    ];
    std::thread::sleep(Duration::from_millis(1500 + 1500));
    for r in &mut rogues {
        r.signal(libc::SIGKILL);
        let _ = r.wait(Duration::from_secs(5));
    }
    let refused = rows(&csv).len();
    let log_refused = f.log();
    // The rig's own nodes: estimates.
    let start = now_ms() + 1000;
    let mut good: Vec<Proc> = cams
        .iter()
        .map(|c| node(&node_cfg, c, start, tmp.path().join(format!("{c}.log"))))
        .collect();
    finish(&mut good, &mut f);
    let accepted = rows(&csv).len();
    eprintln!(
        "estimates from the nodes without credentials: {refused}; from the rig's: {accepted}"
    );
    assert_eq!(refused, 0, "{log_refused}");
    assert!(
        !log_refused.contains("camera node up"),
        "a node without credentials was seen:\n{log_refused}"
    );
    assert!(
        accepted as f64 >= 0.8 * FLIGHT_S * 30.0,
        "{accepted} estimates over TLS\n{}",
        f.log()
    );
}

/// `[zenoh.tls.hosts]`: a host with a good certificate of the rig still cannot speak for a
/// camera that is not its own (the fusion node's access control by certificate name).
#[test]
fn over_tls_a_host_publishes_only_the_cameras_it_is_allowed() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let Some(tmp) = rig_pki(&["fusion", "node-a", "node-b"]) else {
        return;
    };
    let cams = cameras();
    let endpoint = format!("tls/127.0.0.1:{}", common::free_port());
    let zenoh = |host: &str| {
        format!(
            "rig = \"acl\"\nlisten = [\"{endpoint}\"]\nconnect = [\"{endpoint}\"]\ntime_base = \"source\"\n{}\n[zenoh.tls.hosts]\nnode-a = [\"{}\"]\nnode-b = [\"{}\"]",
            tls(tmp.path(), host),
            cams[0],
            cams[1]
        )
    };
    let fusion_cfg = config(tmp.path(), "fusion.toml", &zenoh("fusion"));
    let a_cfg = config(tmp.path(), "node-a.toml", &zenoh("node-a"));
    let b_cfg = config(tmp.path(), "node-b.toml", &zenoh("node-b"));
    let csv = tmp.path().join("estimates.csv");
    let mut f = fusion(&fusion_cfg, &csv, tmp.path().join("fusion.log"));
    // node-b plays both cameras: only its own may come in, and one camera makes no estimate.
    let start = now_ms() + 1500;
    let mut both = Proc::start(
        &[
            "camera-node",
            "--config",
            b_cfg.to_str().unwrap(),
            "--camera",
            &cams[0],
            "--camera",
            &cams[1],
            "--replay",
            flight().to_str().unwrap(),
            "--start-at-unix-ms",
            &start.to_string(),
        ],
        tmp.path().join("node-b-both.log"),
    );
    assert!(
        both.wait(Duration::from_secs(60)).success(),
        "{}",
        both.log()
    );
    std::thread::sleep(Duration::from_millis(300));
    let impersonated = rows(&csv).len();
    let log = f.log();
    let up = |cam: &str| {
        log.lines().map(plain).any(|l| {
            l.contains("camera node up")
                && l.split_whitespace().any(|w| w == format!("camera={cam}"))
        })
    };
    assert!(up(&cams[1]), "its own camera is taken:\n{log}");
    assert!(!up(&cams[0]), "another host's camera was taken:\n{log}");
    assert_eq!(impersonated, 0, "{log}");
    // Each camera from its own host: estimates.
    let start = now_ms() + 1000;
    let mut nodes = vec![
        node(&a_cfg, &cams[0], start, tmp.path().join("node-a.log")),
        node(&b_cfg, &cams[1], start, tmp.path().join("node-b.log")),
    ];
    finish(&mut nodes, &mut f);
    let accepted = rows(&csv).len();
    eprintln!(
        "estimates with node-b speaking for both cameras: {impersonated}; each host its own: {accepted}"
    );
    assert!(
        accepted as f64 >= 0.8 * FLIGHT_S * 30.0,
        "{accepted} estimates\n{}",
        f.log()
    );
}

/// `fisheye-mocap-sitl run --distributed`: each camera in a `fisheye-mocap camera-node` process of its own, over
/// Zenoh to the daemon here. Lockstep, so the flight is the same frame for frame: every
/// estimate the autopilot received equals the single-process flight's.
#[test]
fn with_camera_nodes_in_processes_of_their_own_the_flight_is_the_same() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let exe = PathBuf::from(daemon());
    let sc = fisheye_mocap_sitl::scenario::Scenario::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sitl/scenarios/paper.toml"
    )))
    .unwrap();
    let lenses = fisheye_mocap_sitl::measure::true_lenses(&sc);
    let setup = fisheye_mocap_sitl::measure::prepare(&sc, &lenses).unwrap();
    let fly = |distributed: Option<std::path::PathBuf>| {
        let dir = tempfile::tempdir().unwrap();
        let s = fisheye_mocap_sitl::closed_loop::run(
            &sc,
            &fisheye_mocap_sitl::closed_loop::ClosedLoopOptions {
                heading: Default::default(),
                duration: Some(2.0),
                out: dir.path().to_owned(),
                progress: false,
                faults: Default::default(),
                ui: None,
                vrpn: None,
                distributed,
            },
            &lenses,
            &setup,
        )
        .unwrap();
        let vision = std::fs::read_to_string(dir.path().join("vision.csv")).unwrap();
        // Capture time and position of every estimate received (the latency column differs).
        let rows: Vec<String> = vision
            .lines()
            .map(|l| l.split(',').take(4).collect::<Vec<_>>().join(","))
            .collect();
        (s, rows, dir)
    };
    let (local, a, _) = fly(None);
    let (nodes, b, dir) = fly(Some(exe));
    assert!(
        dir.path().join("camera-node-cam1.log").exists(),
        "the camera nodes did not run"
    );
    assert!(
        local.estimates_received >= 55,
        "{}",
        local.estimates_received
    );
    assert_eq!(
        (local.frames, local.estimates_received),
        (nodes.frames, nodes.estimates_received)
    );
    assert_eq!(a, b, "the estimates differ");
}
