//! The live view (issue 15) against a replay of the checked-in recording: the server's token
//! and assets (always), and, with Chromium and ChromeDriver (`--ignored`, CI installs them), the
//! page in headless Chromium: it must draw both cameras' thumbnails and the 3D view, keep
//! updating, have no console errors, and leave a screenshot in `target/ui-screenshot.png`.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/replay-paper")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

/// A child killed when dropped.
struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `fisheye-mocap replay --ui` of the fixture, looping, with `config` (the fixture's unless
/// given); returns once the view answers.
fn replay_with_view(config: &Path, port: u16) -> Killed {
    replay_with_view_at(config, "127.0.0.1", port)
}

/// [`replay_with_view`] serving on `ip` (beyond loopback the config must have its token).
fn replay_with_view_at(config: &Path, ip: &str, port: u16) -> Killed {
    let out = tempfile::tempdir().unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .arg("replay")
        .arg("--config")
        .arg(config)
        .arg("--data")
        .arg(fixture())
        .arg("--out")
        .arg(out.path().join("r.csv"))
        .arg("--ui")
        .arg(format!("{ip}:{port}"))
        .arg("--loop")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let k = Killed(child);
    let t0 = Instant::now();
    while TcpStream::connect((ip, port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the view never answered"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::mem::forget(out);
    k
}

/// A GET with another `Host` header; the status and the body.
fn http_as(port: u16, host: &str, path: &str) -> (u16, String) {
    request(port, host, "GET", path, None, "")
}

/// One HTTP/1.1 request; the status and the body.
fn http(port: u16, method: &str, path: &str, body: Option<&str>, extra: &str) -> (u16, String) {
    request(
        port,
        &format!("127.0.0.1:{port}"),
        method,
        path,
        body,
        extra,
    )
}

fn request(
    port: u16,
    host: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
    extra: &str,
) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let body = body.unwrap_or("");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n{extra}\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut r = BufReader::new(s);
    let mut status = String::new();
    r.read_line(&mut status).unwrap();
    let code: u16 = status.split_whitespace().nth(1).unwrap().parse().unwrap();
    let mut len = None;
    let mut chunked = false;
    loop {
        let mut h = String::new();
        r.read_line(&mut h).unwrap();
        let h = h.trim_end();
        if h.is_empty() {
            break;
        }
        let lower = h.to_ascii_lowercase();
        if let Some(v) = lower.strip_prefix("content-length:") {
            len = v.trim().parse::<usize>().ok();
        }
        if lower.starts_with("transfer-encoding:") && lower.contains("chunked") {
            chunked = true;
        }
    }
    let mut out = Vec::new();
    if chunked {
        loop {
            let mut l = String::new();
            r.read_line(&mut l).unwrap();
            let n = usize::from_str_radix(l.trim(), 16).unwrap_or(0);
            if n == 0 {
                break;
            }
            let mut c = vec![0; n + 2];
            r.read_exact(&mut c).unwrap();
            out.extend_from_slice(&c[..n]);
        }
    } else if let Some(n) = len {
        out.resize(n, 0);
        r.read_exact(&mut out).unwrap();
    } else {
        r.read_to_end(&mut out).unwrap();
    }
    (code, String::from_utf8_lossy(&out).into_owned())
}

/// The status of a WebSocket upgrade of `path`.
fn upgrade_status(port: u16, path: &str) -> u16 {
    common::ws::connect(&format!("127.0.0.1:{port}"), path, Duration::from_secs(10))
        .unwrap()
        .0
}

#[test]
fn the_view_serves_its_embedded_page_and_asks_for_its_token() {
    // Without a token: the page, its script and the feed.
    let port = free_port();
    let _r = replay_with_view(&fixture().join("daemon.toml"), port);
    let (code, page) = http(port, "GET", "/", None, "");
    assert_eq!(code, 200);
    assert!(page.contains("<script src=\"app.js\">"));
    let (code, js) = http(port, "GET", "/app.js", None, "");
    assert_eq!(code, 200);
    // Everything is served from here: no address elsewhere in the page or its script.
    for asset in [&page, &js] {
        for far in ["http://", "https://", "//cdn", "@import"] {
            assert!(!asset.contains(far), "the page names {far}");
        }
    }
    assert_eq!(upgrade_status(port, "/ws"), 101);
    // Only GET: nothing on the page can change the daemon.
    let (code, _) = http(port, "POST", "/ws", Some("{}"), "");
    assert_eq!(code, 405);

    // With a token in the config: refused without it, served with it.
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let _r = replay_with_view(&config_with_token(dir.path()), port);
    assert_eq!(http(port, "GET", "/", None, "").0, 401);
    assert_eq!(http(port, "GET", "/?token=wrong", None, "").0, 401);
    assert_eq!(upgrade_status(port, "/ws"), 401);
    assert_eq!(upgrade_status(port, "/ws?token=0123456789abcdef-vie"), 401);
    assert_eq!(
        http(port, "GET", "/?token=0123456789abcdef-view", None, "").0,
        200
    );
    assert_eq!(upgrade_status(port, "/ws?token=0123456789abcdef-view"), 101);
    // The page's script carries no data and is loaded without the page's query: it needs no
    // token (it answered 401 before, and a view with a token never left "connecting...").
    assert_eq!(http(port, "GET", "/app.js", None, "").0, 200);
    // Another site's page in the operator's browser, even with the token, gets nothing.
    let addr = format!("127.0.0.1:{port}");
    let status = |host: &str, origin: Option<&str>, path: &str| {
        common::ws::connect_as(&addr, path, host, origin, Duration::from_secs(10))
            .unwrap()
            .0
    };
    let own = format!("http://{addr}");
    assert_eq!(
        status(&addr, Some(&own), "/ws?token=0123456789abcdef-view"),
        101
    );
    assert_eq!(
        status(
            &addr,
            Some("http://evil.example"),
            "/ws?token=0123456789abcdef-view"
        ),
        403
    );
}

#[test]
fn a_page_of_another_site_cannot_read_the_feed() {
    let port = free_port();
    let _r = replay_with_view(&fixture().join("daemon.toml"), port);
    let addr = format!("127.0.0.1:{port}");
    let status = |host: &str, origin: Option<&str>| {
        common::ws::connect_as(&addr, "/ws", host, origin, Duration::from_secs(10))
            .unwrap()
            .0
    };
    // The page itself, loaded from here (by address or as localhost).
    assert_eq!(status(&addr, Some(&format!("http://{addr}"))), 101);
    let local = format!("localhost:{port}");
    assert_eq!(status(&local, Some(&format!("http://{local}"))), 101);
    // A cross-origin upgrade from a page elsewhere.
    assert_eq!(status(&addr, Some("http://evil.example")), 403);
    assert_eq!(status(&addr, Some("null")), 403);
    // DNS rebinding: a name of the attacker's pointed at 127.0.0.1 is same-origin with the
    // view; without a token the view answers only to an address or localhost.
    let rebound = format!("rebind.evil.example:{port}");
    assert_eq!(status(&rebound, Some(&format!("http://{rebound}"))), 403);
    let (code, _) = http_as(port, &rebound, "/");
    assert_eq!(code, 403);
}

#[test]
fn a_view_beyond_loopback_without_a_token_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .args(["replay", "--config"])
        .arg(fixture().join("daemon.toml"))
        .arg("--data")
        .arg(fixture())
        .arg("--out")
        .arg(dir.path().join("r.csv"))
        .args(["--ui", "0.0.0.0:0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("ui.token"), "{err}");
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("{e}: {s}"))
}

/// The page's own counters (`window.__ui`).
fn counters(driver: u16, session: &str) -> serde_json::Value {
    let (_, r) = http(
        driver,
        "POST",
        &format!("/session/{session}/execute/sync"),
        Some(r#"{"script":"return JSON.stringify(window.__ui || null)","args":[]}"#),
        "",
    );
    json(json(&r)["value"].as_str().unwrap_or("null"))
}

#[test]
#[ignore = "needs Chromium and ChromeDriver: apt-get install chromium chromium-driver && cargo test --test ui -- --ignored"]
fn the_page_draws_both_cameras_and_the_room_in_headless_chromium() {
    let port = free_port();
    let _r = replay_with_view(&fixture().join("daemon.toml"), port);
    page_in_chromium(&format!("http://127.0.0.1:{port}/"), "ui-screenshot.png");
}

/// A copy of the fixture's config with `[ui]` asking for [`TOKEN`].
fn config_with_token(dir: &Path) -> PathBuf {
    let cfg = dir.join("daemon.toml");
    let mut text = std::fs::read_to_string(fixture().join("daemon.toml")).unwrap();
    text.push_str(&format!(
        "\n[ui]\nlisten = \"127.0.0.1:1\"\ntoken = \"{TOKEN}\"\n"
    ));
    std::fs::write(&cfg, text).unwrap();
    cfg
}

const TOKEN: &str = "0123456789abcdef-view";

#[test]
#[ignore = "needs Chromium and ChromeDriver: apt-get install chromium chromium-driver && cargo test --test ui -- --ignored"]
fn the_page_works_with_its_token_in_headless_chromium() {
    // The page stayed at "connecting..." whenever a token was set: its script was refused.
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let _r = replay_with_view(&config_with_token(dir.path()), port);
    page_in_chromium(
        &format!("http://127.0.0.1:{port}/?token={TOKEN}"),
        "ui-screenshot-token.png",
    );
}

/// The namespace's address the view is served on beyond loopback.
const NETNS_ADDRESS: &str = "10.253.0.1";
const INNER: &str = "FISHEYE_MOCAP_UI_IN_NETNS";

#[test]
#[ignore = "needs root, ip, Chromium and ChromeDriver: cargo test --test ui -- --ignored"]
fn the_page_works_with_its_token_beyond_loopback_in_a_namespace_of_its_own() {
    // As deployed: the daemon on a LAN address with its token, the browser on another host. A
    // network namespace of this test's own stands for the LAN (`common::netns`): nothing
    // leaves it. This test runs the next one inside it.
    let passed = common::netns::run_inside(
        "fmui",
        NETNS_ADDRESS,
        "inside_a_namespace_the_page_works_with_its_token_on_a_lan_address",
        INNER,
    );
    assert!(
        passed != Some(false),
        "the page beyond loopback failed (above)"
    );
}

#[test]
#[ignore = "run by the_page_works_with_its_token_beyond_loopback_in_a_namespace_of_its_own"]
fn inside_a_namespace_the_page_works_with_its_token_on_a_lan_address() {
    if std::env::var_os(INNER).is_none() {
        eprintln!("SKIPPED here: the namespace test runs this inside its namespace");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let _r = replay_with_view_at(&config_with_token(dir.path()), NETNS_ADDRESS, port);
    // Without the token, nothing but the static script.
    let plain = |path: &str| {
        let mut s = TcpStream::connect((NETNS_ADDRESS, port)).unwrap();
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: {NETNS_ADDRESS}:{port}\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut line = String::new();
        BufReader::new(s).read_line(&mut line).unwrap();
        line.split_whitespace().nth(1).unwrap_or("").to_string()
    };
    assert_eq!(plain("/"), "401");
    assert_eq!(plain("/app.js"), "200");
    let addr = format!("{NETNS_ADDRESS}:{port}");
    let ws = |path: &str| {
        common::ws::connect(&addr, path, Duration::from_secs(10))
            .unwrap()
            .0
    };
    assert_eq!(ws("/ws"), 401);
    assert_eq!(ws(&format!("/ws?token={TOKEN}")), 101);
    page_in_chromium(
        &format!("http://{NETNS_ADDRESS}:{port}/?token={TOKEN}"),
        "ui-screenshot-lan.png",
    );
}

/// Opens `url` in headless Chromium through ChromeDriver and checks the page: both cameras'
/// thumbnails and the 3D view updating, the estimate shown, no console errors, a screenshot in
/// `target/<screenshot>`.
/// The one vehicle's estimate line of the page.
fn one_light_line(est: &str) -> bool {
    (est.starts_with("light: ") || est.starts_with("coasting: ")) && est.contains("light at (")
}

fn page_in_chromium(url: &str, screenshot: &str) {
    page_in_chromium_with(url, screenshot, one_light_line)
}

/// [`page_in_chromium`], the estimate line judged by `estimate_ok`.
fn page_in_chromium_with(url: &str, screenshot: &str, estimate_ok: fn(&str) -> bool) {
    let driver_port = free_port();
    let driver =
        std::env::var("FISHEYE_MOCAP_CHROMEDRIVER").unwrap_or_else(|_| "chromedriver".into());
    let _d = Killed(
        Command::new(&driver)
            .arg(format!("--port={driver_port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run {driver}: {e}")),
    );
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", driver_port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "chromedriver never answered"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let chromium =
        std::env::var("FISHEYE_MOCAP_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let caps = serde_json::json!({"capabilities": {"alwaysMatch": {
        "browserName": "chrome",
        "goog:chromeOptions": {"binary": chromium, "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1500,1100"]},
        "goog:loggingPrefs": {"browser": "ALL"}
    }}});
    let (code, r) = http(driver_port, "POST", "/session", Some(&caps.to_string()), "");
    assert_eq!(code, 200, "{r}");
    let v = json(&r);
    let session = v["value"]["sessionId"].as_str().unwrap().to_string();
    let url = serde_json::json!({ "url": url });
    let (code, r) = http(
        driver_port,
        "POST",
        &format!("/session/{session}/url"),
        Some(&url.to_string()),
        "",
    );
    assert_eq!(code, 200, "{r}");
    std::thread::sleep(Duration::from_secs(2));
    let a = counters(driver_port, &session);
    std::thread::sleep(Duration::from_secs(2));
    let b = counters(driver_port, &session);
    eprintln!("page counters after 2 s: {}", a);
    let n = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(0.0);
    assert!(n(&a, "rooms") >= 1.0, "no room message: {a}");
    assert!(
        n(&b, "states") > n(&a, "states") + 10.0,
        "states stopped: {a} then {b}"
    );
    assert!(
        n(&b, "draws3d") > n(&a, "draws3d"),
        "the 3D view stopped: {a} then {b}"
    );
    for cam in ["0", "1"] {
        let t = |v: &serde_json::Value| v["thumbs"][cam].as_f64().unwrap_or(0.0);
        assert!(
            t(&b) > t(&a),
            "camera {cam}'s thumbnail stopped: {a} then {b}"
        );
    }
    assert_eq!(b["errors"].as_array().map(|e| e.len()), Some(0), "{b}");
    // How old a frame is when its state is on the page (the target: within 100 ms).
    let mut lat: Vec<f64> = b["latencies"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| x.as_f64())
        .collect();
    lat.sort_by(|x, y| x.partial_cmp(y).unwrap());
    if !lat.is_empty() {
        let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
        eprintln!(
            "frame to page: p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms over {} states",
            q(0.5),
            q(0.95),
            q(1.0),
            lat.len()
        );
    }
    // The estimate's line is filled in.
    let (_, r) = http(
        driver_port,
        "POST",
        &format!("/session/{session}/execute/sync"),
        Some(r#"{"script":"return document.getElementById('estimate').textContent","args":[]}"#),
        "",
    );
    let est = json(&r)["value"].as_str().unwrap_or("").to_string();
    assert!(estimate_ok(&est), "{est}");
    // No console errors.
    let (_, r) = http(
        driver_port,
        "POST",
        &format!("/session/{session}/se/log"),
        Some(r#"{"type":"browser"}"#),
        "",
    );
    let logs = json(&r);
    let severe: Vec<&serde_json::Value> = logs["value"]
        .as_array()
        .map(|v| v.iter().filter(|e| e["level"] == "SEVERE").collect())
        .unwrap_or_default();
    assert!(severe.is_empty(), "console errors: {severe:?}");
    // The screenshot.
    let (_, r) = http(
        driver_port,
        "GET",
        &format!("/session/{session}/screenshot"),
        None,
        "",
    );
    use base64::Engine as _;
    let png = base64::engine::general_purpose::STANDARD
        .decode(json(&r)["value"].as_str().unwrap())
        .unwrap();
    let img = image::load_from_memory(&png).unwrap().to_rgb8();
    let mut colours = std::collections::HashSet::new();
    for p in img.pixels().step_by(7) {
        colours.insert(p.0);
    }
    assert!(
        colours.len() > 50,
        "a nearly blank page: {} colours",
        colours.len()
    );
    let shot = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target")
        .join(screenshot);
    std::fs::write(&shot, &png).unwrap();
    eprintln!("screenshot: {}", shot.display());
    let _ = http(
        driver_port,
        "DELETE",
        &format!("/session/{session}"),
        None,
        "",
    );
}

#[test]
fn the_pipeline_does_not_wait_for_a_view_that_is_reading() {
    use fisheye_mocap::pipeline::CameraStage;
    let cfg = fisheye_mocap::config::Config::load(&fixture().join("daemon.toml")).unwrap();
    let setup = cfg.pipeline_setup().unwrap();
    let mut stages = CameraStage::all(&setup);
    let hub = fisheye_mocap::ui::UiHub::new(&stages, &setup, 0.0);
    let mut frame = fisheye_mocap::detect::Frame::new();
    fisheye_mocap::source::load_frame(&fixture().join("cam0/000000.png"), &mut frame).unwrap();
    let obs = stages[0].process(&frame, 1);
    let stage = std::sync::Arc::new(stages.remove(0));
    let frame = std::sync::Arc::new(frame);
    // The view holds camera 0's state: the camera's update must return at once, not wait.
    let guard = hub.cameras[0].lock().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let (h, st, f, o) = (hub.clone(), stage.clone(), frame.clone(), obs.clone());
    std::thread::spawn(move || {
        h.camera_frame(&st, &f, &o, 2);
        let _ = tx.send(());
    });
    assert!(
        rx.recv_timeout(Duration::from_secs(2)).is_ok(),
        "the camera waited for the view"
    );
    assert_eq!(guard.frames, 0, "skipped while the view read it");
    assert!(!guard.shown_fresh);
    drop(guard);
    hub.camera_frame(&stage, &frame, &obs, 3);
    {
        // The camera copied its frame; it did not shrink it.
        let v = hub.cameras[0].lock().unwrap();
        assert_eq!((v.frames, v.shown_fresh, v.thumbnail_seq), (1, true, 0));
        assert_eq!(v.shown.data(), frame.data());
    }
    // The view shrinks it, once.
    let mut scratch = fisheye_mocap::detect::Frame::new();
    let mut spare = fisheye_mocap::ui::thumbnail::Thumbnail::default();
    assert!(hub.refresh_thumbnail(0, &mut scratch, &mut spare));
    assert!(!hub.refresh_thumbnail(0, &mut scratch, &mut spare));
    let v = hub.cameras[0].lock().unwrap();
    assert_eq!((v.thumbnail_seq, v.thumbnail.width), (1, 800 / 4));
    let mut want = fisheye_mocap::ui::thumbnail::Thumbnail::default();
    want.shrink_from(&frame);
    assert_eq!(v.thumbnail, want);
}

/// Reads WebSocket messages (opcode, payload) from `addr`'s feed until `want` says stop or
/// 10 s pass.
fn read_ws(addr: std::net::SocketAddr, mut want: impl FnMut(u8, &[u8]) -> bool) -> bool {
    let (status, mut r) =
        common::ws::connect(&addr.to_string(), "/ws", Duration::from_secs(10)).unwrap();
    assert_eq!(status, 101);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(10) {
        let Ok((op, payload)) = common::ws::read_frame(&mut r) else {
            return false;
        };
        if want(op, &payload) {
            return true;
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_daemon_serves_the_view_and_its_state_follows_the_frames() {
    let ap = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = ap.local_addr().unwrap().port();
    let mut cfg = common::daemon::config("127.0.0.1:0", &format!("udpout:127.0.0.1:{port}"), "");
    cfg.ui = Some(fisheye_mocap::ui::UiSettings::loopback("127.0.0.1:0"));
    let cams = cfg.cameras().unwrap();
    let d = fisheye_mocap::daemon::Daemon::start(&cfg, &Default::default())
        .await
        .unwrap();
    let view = d.ui_address.expect("the view's address");
    let sent = common::daemon::feed(d.listening.tcp().unwrap(), &cams, 0, 30, 3).await;
    let last = sent.last().unwrap().1;
    let (mut room, mut thumbs, mut tracked) = (false, 0, None);
    let seen = tokio::task::spawn_blocking(move || {
        read_ws(view, |op, payload| {
            match op {
                1 => {
                    let m: serde_json::Value = serde_json::from_slice(payload).unwrap();
                    if m["kind"] == "room" {
                        room = m["cameras"].as_array().map(|c| c.len()) == Some(2)
                            && !m["covered"].as_array().unwrap().is_empty();
                    } else if m["estimate"].is_object()
                        && m["cameras"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .all(|c| c["tracking"] == "tracked" && c["reprojection"].is_array())
                    {
                        let p: Vec<f64> = m["estimate"]["position"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|v| v.as_f64().unwrap())
                            .collect();
                        tracked = Some(p);
                    }
                }
                2 => {
                    assert_eq!(payload[0], 1);
                    thumbs += 1;
                }
                _ => {}
            }
            room && thumbs >= 2 && tracked.is_some()
        })
        .then(|| tracked.unwrap())
    })
    .await
    .unwrap();
    let p = seen.expect("room, thumbnails and a tracked state");
    // The light, as the last frames showed it (the filter's estimate).
    let err = ((p[0] - last.x).powi(2) + (p[1] - last.y).powi(2) + (p[2] - last.z).powi(2)).sqrt();
    assert!(err < 5e-3, "the view's estimate is {err} m off the light");
    // The view runs on its own thread, below the pipeline: normal scheduling, nice UI_NICE.
    let ui = ui_threads();
    assert!(!ui.is_empty(), "no thread named ui in this process");
    for (nice, policy) in ui {
        assert_eq!(
            nice,
            fisheye_mocap::ui::server::UI_NICE,
            "the view's thread's nice"
        );
        assert_eq!(policy, 0, "the view's thread's policy (0: SCHED_OTHER)");
    }
    assert_eq!(d.stop().await, 0, "a thread (the view's?) did not stop");
}

/// The (nice, scheduling policy) of every thread of this process named `ui`, from /proc.
fn ui_threads() -> Vec<(i32, u32)> {
    let mut out = Vec::new();
    for t in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        if comm.trim() != "ui" {
            continue;
        }
        let stat = std::fs::read_to_string(t.path().join("stat")).unwrap();
        // After "pid (comm) ": field 3 onwards; nice is field 19, policy field 41.
        let rest: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
        out.push((rest[19 - 3].parse().unwrap(), rest[41 - 3].parse().unwrap()));
    }
    out
}

#[test]
fn the_view_has_a_slot_per_camera_local_or_remote_each_in_its_own() {
    // cam1 from a camera node, cam2 local: the view was built from the local stages alone and
    // looked up by the config's index, so cam2 went into cam1's slot and cam1 was never shown.
    use fisheye_mocap::geometry::Pixel;
    use fisheye_mocap::pipeline::{CameraStage, DetectedBlob, Detections, TrackStatus};
    let text = std::fs::read_to_string(fixture().join("daemon.toml"))
        .unwrap()
        .replace("name = \"cam1\"", "name = \"cam1\"\nsource = \"zenoh\"")
        + "\n[zenoh]\nrig = \"lab\"\nlisten = [\"tcp/127.0.0.1:7447\"]\n";
    let cfg = fisheye_mocap::config::Config::parse(&text, Path::new("mixed.toml")).unwrap();
    let setup = cfg.pipeline_setup().unwrap();
    let mut stages = CameraStage::all(&setup);
    let local = stages.pop().unwrap();
    let mut remote = stages.pop().unwrap();
    assert_eq!(
        (remote.name.as_str(), local.name.as_str()),
        ("cam1", "cam2")
    );
    // Local first, as the daemon holds them.
    let hub = fisheye_mocap::ui::UiHub::new([&local, &remote], &setup, 0.0);
    assert_eq!(hub.cameras.len(), 2);
    assert_eq!(hub.cameras[0].lock().unwrap().name, "cam1");
    assert_eq!(hub.cameras[1].lock().unwrap().name, "cam2");
    // A remote camera's detections land in its own slot, with its blob and ray.
    let d = Detections {
        camera_id: remote.id,
        seq: 1,
        capture_us: 10,
        status: TrackStatus::Tracked,
        blobs: vec![DetectedBlob::isotropic(
            Pixel::new(420.0, 400.0),
            0.05,
            900.0,
            12,
        )],
        candidates: 1,
        static_lights_seen: 0,
        detect_us: 40,
    };
    let o = remote.observe(&d, 11);
    assert!(o.ray.is_some());
    hub.camera_detections(&remote, &d, &o, 11);
    let v = hub.cameras[0].lock().unwrap();
    assert_eq!(v.blobs, vec![Pixel::new(420.0, 400.0)]);
    assert_eq!(v.rays.len(), 1);
    assert_eq!(v.last_frame_us, 11);
    drop(v);
    let other = hub.cameras[1].lock().unwrap();
    assert!(
        other.blobs.is_empty() && other.last_frame_us == 0,
        "cam2's slot was written"
    );
}

/// Config text of two single-light vehicles with the live view on `127.0.0.1:port`.
fn fleet_with_view(port: u16) -> fisheye_mocap::config::Config {
    let text = common::daemon::fleet_config_text(
        "127.0.0.1:0",
        &[
            ("red", [-0.5, 0.3, 1.0], "udpout:127.0.0.1:9"),
            ("blue", [0.5, -0.3, 1.0], "udpout:127.0.0.1:10"),
        ],
    ) + &format!("\n[ui]\nlisten = \"127.0.0.1:{port}\"\n");
    fisheye_mocap::config::Config::parse(&text, Path::new("test.toml")).unwrap()
}

/// Streams `n` frame groups of the two lights of [`fleet_with_view`] flying lines from their
/// pads, in lockstep, about 30 Hz; returns the last positions.
async fn fly_two(
    d: &fisheye_mocap::daemon::Daemon,
    cams: &[fisheye_mocap::camera::Camera],
    n: u64,
) -> [nalgebra::Vector3<f64>; 2] {
    use rand::SeedableRng;
    let mut sock = tokio::net::TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    let mut lights = [nalgebra::Vector3::zeros(); 2];
    for k in 0..n {
        let t = 1_000_000 + k * 33_333;
        let s = 0.002 * (k % 150) as f64;
        lights = [
            nalgebra::Vector3::new(-0.5 + s, 0.3, 1.0),
            nalgebra::Vector3::new(0.5 - s, -0.3, 1.0),
        ];
        common::daemon::send_lights_lockstep(&mut sock, cams, &lights, k, t, &mut rng).await;
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    lights
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_several_vehicles_the_view_shows_each_one() {
    let cfg = fleet_with_view(0);
    let cams = cfg.cameras().unwrap();
    let d = fisheye_mocap::daemon::Daemon::start(&cfg, &Default::default())
        .await
        .unwrap();
    let view = d.ui_address.expect("the view's address");
    let last = fly_two(&d, &cams, 30).await;
    let seen = tokio::task::spawn_blocking(move || {
        read_ws(view, |op, payload| {
            if op != 1 {
                return false;
            }
            let m: serde_json::Value = serde_json::from_slice(payload).unwrap();
            let Some(vs) = m["vehicles"].as_array() else {
                return false;
            };
            let names: Vec<&str> = vs.iter().filter_map(|v| v["name"].as_str()).collect();
            let near = |v: &serde_json::Value, p: &nalgebra::Vector3<f64>| {
                v["estimate"]["position"].as_array().is_some_and(|a| {
                    let q: Vec<f64> = a.iter().filter_map(|x| x.as_f64()).collect();
                    q.len() == 3 && (nalgebra::Vector3::new(q[0], q[1], q[2]) - p).norm() < 0.01
                })
            };
            // Each camera sees the lights (every blob's rays: no one light is "tracked").
            let cams_see = m["cameras"]
                .as_array()
                .is_some_and(|c| c.iter().all(|c| c["tracking"] == "tracked"));
            names == ["red", "blue"] && near(&vs[0], &last[0]) && near(&vs[1], &last[1]) && cams_see
        })
    })
    .await
    .unwrap();
    d.stop().await;
    assert!(seen, "the view never showed both vehicles where they are");
}

#[test]
#[ignore = "needs Chromium and ChromeDriver: apt-get install chromium chromium-driver && cargo test --test ui -- --ignored"]
fn with_several_vehicles_the_page_names_each_one_in_headless_chromium() {
    let port = free_port();
    let cfg = fleet_with_view(port);
    let cams = cfg.cameras().unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let d = rt
        .block_on(fisheye_mocap::daemon::Daemon::start(
            &cfg,
            &Default::default(),
        ))
        .unwrap();
    // The vehicles fly while the page loads and draws (about 12 s of frames).
    let feeder = rt.spawn(async move {
        fly_two(&d, &cams, 400).await;
        d
    });
    page_in_chromium_with(
        &format!("http://127.0.0.1:{port}/"),
        "ui-fleet-screenshot.png",
        |est| {
            ["red ", "blue "].iter().all(|n| {
                est.contains(&format!("{n}light: (")) || est.contains(&format!("{n}coasting: ("))
            })
        },
    );
    let d = rt.block_on(feeder).unwrap();
    rt.block_on(d.stop());
}

#[test]
fn a_replayed_fleet_flight_shows_every_vehicle_in_the_view() {
    // `fisheye-mocap-sitl record` of the pads scenario (three single lights), then the daemon
    // binary's `replay --ui --loop`: the view's feed names all three, each estimate on its own
    // vehicle's recorded path (within 1 cm of it, nearer it than the others').
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/scenarios/pads.toml");
    let sc = fisheye_mocap_sitl::scenario::Scenario::load(&path).unwrap();
    let lenses = fisheye_mocap_sitl::measure::true_lenses(&sc);
    let setup = fisheye_mocap_sitl::measure::prepare(&sc, &lenses).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let r = fisheye_mocap_sitl::record::record(&sc, &data, Some(3.0), &lenses, &setup).unwrap();
    // Each vehicle's recorded light positions.
    let paths: Vec<Vec<nalgebra::Vector3<f64>>> = r
        .truths
        .iter()
        .map(|(_, p)| {
            fisheye_mocap::report::inputs::read_truth_columns(
                p,
                ["light_x_m", "light_y_m", "light_z_m"],
            )
            .unwrap()
        })
        .collect();
    let port = free_port();
    let _replay = Killed(
        Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
            .arg("replay")
            .arg("--config")
            .arg(data.join("daemon.toml"))
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(dir.path().join("estimates.csv"))
            .args(["--ui", &format!("127.0.0.1:{port}"), "--loop"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the view never answered"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let addr: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let mut last = String::new();
    let seen = read_ws(addr, |op, payload| {
        if op != 1 {
            return false;
        }
        let m: serde_json::Value = serde_json::from_slice(payload).unwrap();
        let Some(vs) = m["vehicles"].as_array() else {
            return false;
        };
        let names: Vec<&str> = vs.iter().filter_map(|v| v["name"].as_str()).collect();
        last = format!("{names:?}");
        let on_own_path = |i: usize, v: &serde_json::Value| {
            let Some(a) = v["estimate"]["position"].as_array() else {
                return false;
            };
            let q: Vec<f64> = a.iter().filter_map(|x| x.as_f64()).collect();
            if q.len() != 3 {
                return false;
            }
            let p = nalgebra::Vector3::new(q[0], q[1], q[2]);
            let d = |k: usize| {
                paths[k]
                    .iter()
                    .map(|t| (t - p).norm())
                    .fold(f64::INFINITY, f64::min)
            };
            d(i) < 0.01 && (0..3).filter(|k| *k != i).all(|k| d(i) < d(k))
        };
        names == ["red", "green", "blue"] && vs.iter().enumerate().all(|(i, v)| on_own_path(i, v))
    });
    assert!(
        seen,
        "the view never showed the three vehicles on their paths (last: {last})"
    );
}
