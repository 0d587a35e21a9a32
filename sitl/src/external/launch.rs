//! Starting a real autopilot SITL for one flight, and stopping it by its PID.
//!
//! The autopilot comes as an archive (`ardupilot-copter-sitl.tar.gz`, `px4-sih-sitl.tar.gz`,
//! unpacked once next to the run) or as an unpacked folder. Run as root, the whole harness
//! moves into a network namespace of its own first ([`isolate_network`]), so the SITL's fixed
//! ports collide with nothing and every socket stays on that namespace's loopback. Each flight
//! starts from the defaults (a fresh working folder) with the vision parameters below.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::Context;

use super::Simulator;

/// The parameters that make each autopilot use our vision messages, and fuse them as precise
/// as they are (README, "Real autopilots").
pub fn vision_parameters(sim: Simulator) -> &'static [(&'static str, &'static str)] {
    match sim {
        Simulator::ArduPilot => &[
            ("VISO_TYPE", "1"),
            ("GPS1_TYPE", "0"),
            ("EK3_SRC1_POSXY", "6"),
            ("EK3_SRC1_POSZ", "6"),
            ("EK3_SRC1_VELXY", "0"),
            ("EK3_SRC1_VELZ", "0"),
            ("EK3_SRC1_YAW", "1"),
            // AP_VisualOdom floors the error it passes to EKF3 at this (0.2 m by default).
            ("VISO_POS_M_NSE", "0.01"),
            // Capture to arrival: the usec is the capture time, the frames arrive within 2 ms.
            ("VISO_DELAY_MS", "2"),
        ],
        Simulator::Px4 => &[
            ("EKF2_EV_CTRL", "3"),
            ("EKF2_HGT_REF", "3"),
            ("EKF2_GPS_CTRL", "0"),
            ("EKF2_BARO_CTRL", "0"),
            ("SYS_HAS_GPS", "0"),
            ("EKF2_EV_NOISE_MD", "0"),
            // EKF2 fuses max(ours, EKF2_EVP_NOISE^2, 1 cm^2): 0.01 lets it use what we measure.
            ("EKF2_EVP_NOISE", "0.01"),
            // The vision height's variance is also floored at the larger roll/pitch variance
            // of the message, itself floored at EKF2_EVA_NOISE^2 (ev_height_control.cpp,
            // EKF2.cpp): the default 0.1 rad fused every height as 10 cm of doubt.
            ("EKF2_EVA_NOISE", "0.01"),
            // The delayed-time horizon: the output predictor carries the estimate that far on
            // the IMU alone. Our samples are at most about 35 ms old when they arrive. EKF2
            // raises it to the largest sensor delay it is built with, used or not
            // (EKF2::VerifyParams): the airspeed's default EKF2_ASP_DELAY of 100 ms makes it
            // 100 here (the ulog's EKF2_DELAY_MAX), against 200 by default. EKF2_ASP_DELAY 0
            // makes it 40: truth-fed flights went to 9.4-10.8 / 6.9-7.7 mm (from 13.3-14.5 / 9.7-10.4), but ours did not
            // follow (16.0 / 8.3 mm, 1.69x the baseline), because SIH's PX4 stamps our samples
            // on arrival for the first 50 s (its TIMESYNC has not converged; SIH's clock skew
            // of about 1% unsettles it after), so our capture-to-arrival time becomes lag
            // that the shorter horizon no longer hides. Left at its default until the
            // harness's PX4 time mapping is solved.
            ("EKF2_DELAY_MAX", "40"),
        ],
    }
}

/// Settings that match EKF2 to the simulator rather than to our messages: SIH's simulated IMU
/// is far noisier than EKF2's defaults assume (its ulog's vehicle_imu_status: accelerometer
/// sigma 0.49 / 1.60 / 1.30 m/s^2, gyro 0.137 / 0.070 / 0.029 rad/s per 250 Hz sample, against
/// EKF2_ACC_NOISE 0.35 and EKF2_GYR_NOISE 0.015). With the defaults EKF2 trusts that IMU over
/// the vision, its attitude wanders by degrees and its accelerometer bias runs into its limit.
/// And its output predictor, which carries the estimate from the delayed horizon to now on
/// that IMU, drifts 1.4 cm (median) from the filter between corrections at the default time
/// constants of 0.25 s; at 0.1 s, 0.6 cm. Truth-fed flights, hold and square, horizontal /
/// vertical RMS: 43.8 / 62.7 mm with the defaults, 20.9 / 15.3 mm with the noises, 13.5 /
/// 10.2 mm with the time constants too. Not for real hardware, whose IMU the defaults describe.
pub fn simulator_parameters(sim: Simulator) -> &'static [(&'static str, &'static str)] {
    match sim {
        Simulator::ArduPilot => &[],
        Simulator::Px4 => &[
            ("EKF2_ACC_NOISE", "1.5"),
            ("EKF2_GYR_NOISE", "0.14"),
            ("EKF2_TAU_POS", "0.1"),
            ("EKF2_TAU_VEL", "0.1"),
        ],
    }
}

/// With an LED constellation: our yaw replaces the compass (README, "Yaw from an LED
/// constellation"). ArduPilot: EKF3 takes its yaw from ExternalNav, the compasses are not
/// used, and AP_VisualOdom floors the yaw error it hands EKF3 at VISO_YAW_M_NSE (0.2 rad by
/// default; ours is about 0.001). PX4: EKF2 fuses vision yaw too (EV_CTRL bit 3) and has no
/// magnetometer.
pub fn yaw_parameters(sim: Simulator) -> &'static [(&'static str, &'static str)] {
    match sim {
        Simulator::ArduPilot => &[
            ("EK3_SRC1_YAW", "6"),
            ("COMPASS_USE", "0"),
            ("COMPASS_USE2", "0"),
            ("COMPASS_USE3", "0"),
            ("VISO_YAW_M_NSE", "0.01"),
        ],
        Simulator::Px4 => &[
            ("EKF2_EV_CTRL", "11"),
            ("SYS_HAS_MAG", "0"),
            ("EKF2_MAG_TYPE", "5"),
        ],
    }
}

/// Every parameter a flight starts with: the vision ones, the simulator's, and with `yaw`
/// (an LED constellation) [`yaw_parameters`] over them.
pub fn parameters(sim: Simulator, yaw: bool) -> Vec<(&'static str, &'static str)> {
    let mut out: Vec<(&str, &str)> = Vec::new();
    let extra: &[(&str, &str)] = if yaw { yaw_parameters(sim) } else { &[] };
    for (k, v) in vision_parameters(sim)
        .iter()
        .chain(simulator_parameters(sim))
        .chain(extra)
    {
        match out.iter_mut().find(|(n, _)| n == k) {
            Some(slot) => slot.1 = v,
            None => out.push((k, v)),
        }
    }
    out
}

/// A running SITL.
pub struct Autopilot {
    child: Child,
    pub log: PathBuf,
}

impl Autopilot {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// SIGTERM, then SIGKILL after 5 s.
    pub fn stop(mut self) {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: signalling our own child by its PID.
        unsafe {
            libc::kill(pid, libc::SIGTERM);
        }
        for _ in 0..50 {
            if !self.running() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Autopilot {
    fn drop(&mut self) {
        if self.running() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Moves this thread (and every thread and process it starts from now on) into a new network
/// namespace with only its loopback up. Needs root; `Ok(false)` when not root.
pub fn isolate_network() -> anyhow::Result<bool> {
    // SAFETY: plain syscalls without pointers.
    if unsafe { libc::geteuid() } != 0 {
        return Ok(false);
    }
    // SAFETY: as above; affects the calling thread, which is what we want.
    if unsafe { libc::unshare(libc::CLONE_NEWNET) } != 0 {
        anyhow::bail!(
            "cannot create a network namespace: {}",
            std::io::Error::last_os_error()
        );
    }
    let st = Command::new("ip")
        .args(["link", "set", "lo", "up"])
        .status()
        .context("running `ip link set lo up` in the new network namespace (iproute2)")?;
    anyhow::ensure!(
        st.success(),
        "`ip link set lo up` failed in the new namespace"
    );
    Ok(true)
}

/// The folder holding the autopilot: `path` itself, or the archive unpacked into `scratch`.
pub fn unpack(path: &Path, scratch: &Path) -> anyhow::Result<PathBuf> {
    if path.is_dir() {
        return Ok(path.to_path_buf());
    }
    anyhow::ensure!(
        path.is_file(),
        "--autopilot {}: no such file or folder",
        path.display()
    );
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let dir = scratch.join(name.trim_end_matches(".tar.gz").trim_end_matches(".tgz"));
    if !dir.join(".unpacked").exists() {
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let st = Command::new("tar")
            .arg("xzf")
            .arg(path)
            .arg("-C")
            .arg(&dir)
            .status()
            .context("running tar")?;
        anyhow::ensure!(st.success(), "{}: tar could not unpack it", path.display());
        std::fs::write(dir.join(".unpacked"), "")?;
    }
    Ok(dir)
}

fn find(dir: &Path, candidates: &[&str]) -> Option<PathBuf> {
    candidates.iter().map(|c| dir.join(c)).find(|p| p.is_file())
}

/// Starts the autopilot found in `dir` with its working files in `work` (emptied first).
pub fn start(sim: Simulator, dir: &Path, work: &Path, yaw: bool) -> anyhow::Result<Autopilot> {
    start_instance(sim, dir, work, yaw, 0, ARDUPILOT_HOME)
}

/// [`start`] as ArduPilot's instance `instance` (`-I`: every port 10 per instance higher,
/// [`instance_addresses`]) with its home at `home` (`lat,lon,alt,heading`); PX4 runs one
/// instance only.
pub fn start_instance(
    sim: Simulator,
    dir: &Path,
    work: &Path,
    yaw: bool,
    instance: u16,
    home: &str,
) -> anyhow::Result<Autopilot> {
    anyhow::ensure!(
        instance == 0 || sim == Simulator::ArduPilot,
        "only ArduPilot's SITL runs several instances here"
    );
    if work.exists() {
        std::fs::remove_dir_all(work)
            .with_context(|| format!("{}: cannot empty", work.display()))?;
    }
    std::fs::create_dir_all(work).with_context(|| format!("{}: cannot create", work.display()))?;
    let log = work.join("autopilot.log");
    let out = std::fs::File::create(&log).with_context(|| format!("{}", log.display()))?;
    let err = out.try_clone()?;
    let child = match sim {
        Simulator::ArduPilot => {
            let bin =
                find(dir, &["ardupilot-sitl/arducopter", "arducopter"]).with_context(|| {
                    format!("{}: no ardupilot-sitl/arducopter in it", dir.display())
                })?;
            let parm = bin.with_file_name("copter.parm");
            let vision = work.join("vision.parm");
            let text: String = parameters(sim, yaw)
                .iter()
                .map(|(k, v)| format!("{k} {v}\n"))
                .collect();
            std::fs::write(&vision, text)?;
            let mut defaults = vision.display().to_string();
            if parm.is_file() {
                defaults = format!("{},{defaults}", parm.display());
            }
            let mut c = Command::new(&bin);
            c.args(["--model", "+", "--speedup", "1"])
                .arg(format!("-I{instance}"))
                .args(["--home", home])
                .arg("--defaults")
                .arg(defaults)
                .current_dir(work)
                .stdin(Stdio::null())
                .stdout(out)
                .stderr(err);
            ahead_of_the_harness(&mut c);
            c.spawn()
                .with_context(|| format!("starting {}", bin.display()))?
        }
        Simulator::Px4 => {
            let run = find(dir, &["px4-sitl/run.sh", "run.sh"])
                .with_context(|| format!("{}: no px4-sitl/run.sh in it", dir.display()))?;
            let rootfs = work.join("rootfs");
            std::fs::create_dir_all(&rootfs)?;
            let mut c = Command::new("sh");
            c.arg(&run)
                .env("PX4_ROOTFS", &rootfs)
                .current_dir(work)
                .stdin(Stdio::null())
                .stdout(out)
                .stderr(err);
            // A PX4_PARAM_<NAME> already in the harness's environment wins: that is how a
            // user tries other settings without rebuilding.
            for (k, v) in parameters(sim, yaw) {
                let name = format!("PX4_PARAM_{k}");
                if std::env::var_os(&name).is_none() {
                    c.env(name, v);
                }
            }
            ahead_of_the_harness(&mut c);
            c.spawn()
                .with_context(|| format!("starting {}", run.display()))?
        }
    };
    Ok(Autopilot { child, log })
}

/// The scheduling priority the SITL runs at when we may raise it (root): a SITL keeps its
/// simulated clock by the wall clock only while it gets the CPU, and on 2 cores the harness's
/// rendering and calibration starved it: PX4's clock then fell behind by up to 340 ms per
/// second (its timesync_status), its TIMESYNC filter reset ("time jump detected") and the
/// flight's estimate went 0.9 m off. Negative is ahead of everything at the default 0.
const SITL_NICE: libc::c_int = -10;

/// Runs the child at [`SITL_NICE`], and with it every process it starts; left at the default
/// when that is not allowed (not root).
fn ahead_of_the_harness(c: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: setpriority is async-signal-safe and touches only the child being started; its
    // failure (not permitted) is ignored on purpose.
    unsafe {
        c.pre_exec(|| {
            libc::setpriority(libc::PRIO_PROCESS, 0, SITL_NICE);
            Ok(())
        });
    }
}

/// ArduPilot SITL's home: the README's (Canberra model field).
pub const ARDUPILOT_HOME: &str = "-35.363261,149.165230,584,0";

/// The connections of a flight for each autopilot: (truth, daemon link, pilot).
pub fn addresses(sim: Simulator) -> (&'static str, &'static str, &'static str) {
    match sim {
        // 5760 first: the simulation starts when its first client connects.
        Simulator::ArduPilot => (
            "tcpout:127.0.0.1:5760",
            "tcpout:127.0.0.1:5762",
            "tcpout:127.0.0.1:5763",
        ),
        // The GCS link (18570 -> 14550) for truth (the SIH display link's HIL_STATE_QUATERNION
        // holds a position that never moves), the offboard link (14580 -> 14540) for the
        // daemon, the payload link (14280 -> 14030, 4000 bytes/s from PX4) for the pilot.
        Simulator::Px4 => (
            "udpin:127.0.0.1:14550",
            "udpin:127.0.0.1:14540",
            "udpin:127.0.0.1:14030",
        ),
    }
}

/// ArduPilot instance `instance`'s connections (truth, daemon link, pilot): [`addresses`]' ports
/// 10 per instance higher, as `-I` moves them.
pub fn instance_addresses(instance: u16) -> (String, String, String) {
    let port = |p: u16| format!("tcpout:127.0.0.1:{}", p + 10 * instance);
    (port(5760), port(5762), port(5763))
}
