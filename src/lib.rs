//! fisheye-mocap: drone positioning from fixed wall-mounted fisheye cameras.
//!
//! The data flows one way: frames -> detected lights -> rays in the room frame ->
//! triangulated, filtered position -> MAVLink. Conventions (frames, units, pixel origin,
//! rotation direction) are in `docs/conventions.md` and in [`geometry`]. The layers, and what
//! may import what, are in `docs/architecture.md` (checked by `tests/layers.rs`).

pub mod calib;
pub mod camera;
pub mod clock;
pub mod config;
pub mod daemon;
pub mod detect;
pub mod fusion;
pub mod geometry;
pub mod link;
pub mod net;
pub mod pipeline;
pub mod refine_flight;
pub mod replay;
pub mod report;
pub mod source;
pub mod ui;
pub mod vrpn;

/// A future of the library's public API, boxed so that its body (the whole daemon's start or
/// stop, a link's run) is compiled once, in this crate. Returned as `impl Future` (an
/// `async fn`), it was compiled again in every crate that awaited it: each daemon test, the
/// binary, the SITL (7 daemon tests took 27 to 51 s each to build, now 2 s).
pub type BoxedFuture<'a, T> = std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send + 'a>>;

/// An error and its causes as one line, each cause's text once: the library's errors name
/// their cause in their own message (`"{path}: cannot read: {source}"`), so printing the whole
/// chain after it would say the cause twice. What both binaries print after `error: `.
pub fn error_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut line = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
        cause = c.source();
    }
    line
}

#[cfg(test)]
mod tests {
    #[derive(Debug, thiserror::Error)]
    #[error("{path}: cannot read: {source}")]
    struct Named {
        path: String,
        #[source]
        source: std::io::Error,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("the replay")]
    struct Outer(#[source] Named);

    #[test]
    fn an_error_line_says_each_cause_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let named = Named {
            path: "d/index.csv".into(),
            source: io(),
        };
        assert_eq!(
            super::error_line(&named),
            "d/index.csv: cannot read: no such file"
        );
        let outer = Outer(Named {
            path: "d/index.csv".into(),
            source: io(),
        });
        assert_eq!(
            super::error_line(&outer),
            "the replay: d/index.csv: cannot read: no such file"
        );
    }
}
