//! The `fisheye-mocap` command line: parses the arguments and dispatches to [`cli`], one file
//! per command group. Exit status: 0 done, 1 done with a finding (a failed check, unreadable
//! frames), 2 an error (bad config, bad arguments, I/O).

mod cli;

use std::process::ExitCode;

use clap::Parser;
use cli::{calibrate, detect, report, run, CalibrateCommand, Cli, Command};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Calibrate(c) => match c {
            CalibrateCommand::Intrinsics {
                images,
                board,
                square,
                model,
                out,
            } => calibrate::calibrate_intrinsics(images, *board, *square, *model, out),
            CalibrateCommand::Extrinsics {
                images,
                intrinsics,
                pattern,
                position,
                sigma_px,
                out,
            } => calibrate::calibrate_extrinsics(
                images,
                intrinsics,
                pattern,
                *position,
                *sigma_px,
                out.as_deref(),
            ),
            CalibrateCommand::Refine {
                config,
                data,
                pattern,
                sigma_px,
                out,
            } => calibrate::calibrate_refine(config, data, pattern, *sigma_px, out.as_deref()),
            CalibrateCommand::Noise { images } => calibrate::calibrate_noise(images),
            CalibrateCommand::Import {
                file,
                format,
                camera,
                out,
            } => calibrate::calibrate_import(file, *format, camera.as_deref(), out),
        }
        .map(|()| true),
        Command::Check { config } => match run::check(config) {
            Ok(b) => Ok(b),
            Err(code) => return code,
        },
        Command::Run {
            config,
            dry_run,
            status_every,
            estimates,
        } => match run::run(config, *dry_run, *status_every, estimates.clone()) {
            Ok(r) => r,
            Err(code) => return code,
        },
        Command::CameraNode {
            config,
            cameras,
            replay,
            start_at_unix_ms,
            stream_listen,
            status_every,
        } => match run::camera_node(
            config,
            cameras,
            replay.as_deref(),
            *start_at_unix_ms,
            stream_listen.clone(),
            *status_every,
        ) {
            Ok(r) => r,
            Err(code) => return code,
        },
        Command::Report {
            run,
            truth,
            estimates,
            tlog,
            config,
            window,
            out,
        } => report::report(
            run.as_deref(),
            truth.as_deref(),
            estimates,
            tlog.as_deref(),
            config.as_deref(),
            *window,
            out.as_deref(),
        )
        .map(|()| true),
        Command::Replay {
            config,
            data,
            out,
            realtime,
            link,
            ui,
            forever,
            vrpn,
        } => match run::replay(
            config,
            data,
            out,
            fisheye_mocap::replay::ReplayOptions {
                realtime: *realtime,
                link: link.clone(),
                ui: None,
                forever: *forever,
                vrpn: None,
            },
            ui.clone(),
            vrpn.clone(),
        ) {
            Ok(r) => r,
            Err(code) => return code,
        },
        Command::Detect { frames, opts, json } => detect::detect(frames, opts, *json),
        Command::LearnStatic {
            frames,
            opts,
            tolerance,
            out,
            config,
            camera,
        } => detect::learn_static(
            frames,
            opts,
            *tolerance,
            out.as_deref(),
            config.as_deref().zip(camera.as_deref()),
        )
        .map(|()| true),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {}", fisheye_mocap::error_line(e.as_ref()));
            ExitCode::from(2)
        }
    }
}
