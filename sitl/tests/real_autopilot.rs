//! The product's acceptance test: the default mission (take off from the floor to 1 m, hold
//! 30 s, a 1 m square at 0.5 m/s, land) flown on the real ArduPilot and PX4 SITLs from the
//! archives in `../shared/sitl/`, each autopilot in a network namespace of its own. The harness
//! judges every flight against the bounds and exits non-zero when one is broken.
//!
//! Both fly with our vision and with the truth-fed baseline. ArduPilot must pass. PX4 is
//! flown and reported but not yet asserted: SIH holds only 5-6 cm even on truth-made vision
//! (heading from its simulated magnetometer), so the 2 cm bound fails for the baseline too
//! (open in the real-autopilot issue); the test prints its verdict so that every CI run shows
//! where it stands.
//!
//! Skips (with the reason) when the archives are absent (a user's machine), when not root (no
//! network namespaces), or in a debug build (the frames are rendered in real time):
//! `cargo test --release -p fisheye-mocap-sitl --test real_autopilot -- --nocapture`.

use std::path::PathBuf;
use std::process::Command;

fn sitl_dir() -> PathBuf {
    match std::env::var_os("FISHEYE_MOCAP_SITL_DIR") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/sitl"),
    }
}

fn skip_reason() -> Option<String> {
    if cfg!(debug_assertions) {
        return Some(
            "a debug build cannot render in real time: cargo test --release -p fisheye-mocap-sitl --test real_autopilot"
                .into(),
        );
    }
    // SAFETY: a plain syscall.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root: each autopilot needs a network namespace of its own".into());
    }
    for a in ["ardupilot-copter-sitl.tar.gz", "px4-sih-sitl.tar.gz"] {
        if !sitl_dir().join(a).is_file() {
            return Some(format!(
                "{} not found (set FISHEYE_MOCAP_SITL_DIR to the folder of the SITL archives)",
                sitl_dir().join(a).display()
            ));
        }
    }
    None
}

#[test]
fn the_default_mission_flies_on_ardupilot_and_px4() {
    if let Some(why) = skip_reason() {
        eprintln!("SKIPPED real_autopilot: {why}");
        return;
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let scenario = root.join("sitl/scenarios/paper.toml");
    let out = root.join("target/real-autopilot");
    let _ = std::fs::remove_dir_all(&out);
    // Both autopilots at once, each in its own namespace (the harness unshares it).
    let runs: Vec<_> = [
        ("ardupilot", "ardupilot-copter-sitl.tar.gz", "both"),
        ("px4", "px4-sih-sitl.tar.gz", "both"),
    ]
    .into_iter()
    .map(|(sim, archive, feed)| {
        let dir = out.join(sim);
        let child = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap-sitl"))
            .arg("external")
            .arg(&scenario)
            .args(["--sim", sim, "--feed", feed, "--mission", "square"])
            .arg("--autopilot")
            .arg(sitl_dir().join(archive))
            .arg("--out")
            .arg(&dir)
            .stdout(std::fs::File::create(out_file(&out, sim, "stdout")).expect("stdout file"))
            .stderr(std::fs::File::create(out_file(&out, sim, "stderr")).expect("stderr file"))
            .spawn()
            .expect("the harness starts");
        (sim, dir, child)
    })
    .collect();
    let mut failed = Vec::new();
    for (sim, dir, mut child) in runs {
        let status = child.wait().expect("the harness ran");
        let stdout = std::fs::read_to_string(out_file(&out, sim, "stdout")).unwrap_or_default();
        println!("==== {sim} ({})\n{stdout}", dir.display());
        if sim == "px4" {
            println!(
                "---- px4: not asserted (SIH misses the 2 cm bound on truth-made vision too): exit {status}"
            );
            continue;
        }
        if !status.success() {
            let stderr = std::fs::read_to_string(out_file(&out, sim, "stderr")).unwrap_or_default();
            let tail: Vec<&str> = stderr.lines().rev().take(30).collect();
            println!(
                "---- {sim} stderr (last lines)\n{}",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
            failed.push(sim);
        }
    }
    assert!(
        failed.is_empty(),
        "the real-autopilot verdict failed for {failed:?} (see above)"
    );
}

fn out_file(out: &std::path::Path, sim: &str, what: &str) -> PathBuf {
    let _ = std::fs::create_dir_all(out);
    out.join(format!("{sim}.{what}.log"))
}
