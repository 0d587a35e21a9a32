//! The `fisheye-mocap` command line.

use clap::Parser;

#[derive(Parser)]
#[command(
    name = "fisheye-mocap",
    version,
    about = "Drone positioning from wall-mounted fisheye cameras"
)]
struct Cli {}

fn main() -> anyhow::Result<()> {
    let _cli = Cli::parse();
    Ok(())
}
