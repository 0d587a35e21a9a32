//! The `fisheye-mocap-sitl` harness.

fn main() {
    println!("fisheye-mocap-sitl: the SITL harness is not built yet (issue 5)");
}
