//! The page's server (axum, HTTP/1.1 and WebSocket on tokio): `GET /` (the page), `GET /app.js`,
//! `GET /ws` (the live feed). The daemon runs it on a thread of its own below the pipeline's
//! priority ([`Bound::spawn`]). Every asset is compiled into the binary; nothing is fetched from
//! elsewhere. It only shows: no route changes the daemon, messages from the page are read and
//! ignored. With a token set, the page and the feed ask for it (`?token=`; the page passes
//! its own on to the feed); `/app.js` is the same static code for everyone and carries no data,
//! so it asks for none (a browser loads it without the page's query). The feed also refuses a
//! WebSocket upgrade from another site's page, and without a token a `Host` that is not an
//! address ([`UiSettings::check_origin`]).
//!
//! The feed sends the `room` message on connecting (again when a pose becomes known), then every
//! [`STATE_PERIOD`] the newest `state`, and each camera's thumbnail when there is a new one, as a
//! binary message: byte 0 = 1, byte 1 = camera index, then little-endian u16 width, u16 height,
//! u16 shrink factor, u64 thumbnail sequence, and the grey pixels row by row. A client that
//! reads slowly gets fewer states, never older ones: ticks it misses are skipped.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use tokio::sync::{watch, Semaphore};

use super::hub::UiHub;
use super::settings::UiSettings;
use super::snapshot;
use crate::detect::Frame;

/// A state this often, at most.
pub const STATE_PERIOD: Duration = Duration::from_millis(50);
/// Pages watching at once, at most.
pub const MAX_VIEWERS: usize = 8;
/// A send that takes longer than this ends the connection.
const SEND_TIMEOUT: Duration = Duration::from_secs(2);

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'";

/// Why the view could not start.
#[derive(Debug, thiserror::Error)]
pub enum UiError {
    #[error("ui.listen: {0}")]
    Settings(#[from] super::settings::UiSettingsError),
    #[error("ui.listen {listen}: cannot listen: {source}")]
    Bind {
        listen: String,
        #[source]
        source: std::io::Error,
    },
}

/// The room message and the number of known poses it was made with.
type RoomCache = Arc<Mutex<Option<(usize, Arc<String>)>>>;

#[derive(Clone)]
struct AppState {
    settings: Arc<UiSettings>,
    hub: Arc<UiHub>,
    viewers: Arc<Semaphore>,
    room: RoomCache,
}

/// A bound view, ready to serve.
pub struct Bound {
    listener: tokio::net::TcpListener,
    pub address: SocketAddr,
    state: AppState,
}

/// Binds the view's address (so that a busy port is an error at start).
pub async fn bind(settings: &UiSettings, hub: Arc<UiHub>) -> Result<Bound, UiError> {
    let addr = settings.address()?;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| UiError::Bind {
            listen: settings.listen.clone(),
            source,
        })?;
    let address = listener.local_addr().map_err(|source| UiError::Bind {
        listen: settings.listen.clone(),
        source,
    })?;
    Ok(Bound {
        listener,
        address,
        state: AppState {
            settings: Arc::new(settings.clone()),
            hub,
            viewers: Arc::new(Semaphore::new(MAX_VIEWERS)),
            room: Arc::new(Mutex::new(None)),
        },
    })
}

/// The nice value of the view's thread: below the pipeline's (0, or a real-time priority).
pub const UI_NICE: i32 = 10;

impl Bound {
    /// Serves until `shutdown` turns true on a thread of its own, named `ui`, with a
    /// single-threaded runtime of its own, at the lowest priority of the process: normal
    /// scheduling (SCHED_OTHER, even when the daemon runs at a real-time priority, as the
    /// shipped systemd unit runs it) and nice [`UI_NICE`]. So a viewer's JSON, thumbnails and
    /// WebSocket writes never hold up a frame's read, its detection or its message: the
    /// pipeline's threads preempt the view's, never the reverse. The threads it starts (the
    /// room's covered volume) inherit that priority.
    pub fn spawn(
        self,
        shutdown: watch::Receiver<bool>,
    ) -> std::io::Result<std::thread::JoinHandle<()>> {
        let Bound {
            listener,
            address: _,
            state,
        } = self;
        // The listener moves to the view's own runtime.
        let listener = listener.into_std()?;
        std::thread::Builder::new()
            .name("ui".into())
            .spawn(move || {
                lower_this_thread();
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        tracing::warn!(error = %e, "the live view cannot start its runtime");
                        return;
                    }
                };
                rt.block_on(async move {
                    match tokio::net::TcpListener::from_std(listener) {
                        Ok(listener) => serve(listener, state, shutdown).await,
                        Err(e) => tracing::warn!(error = %e, "the live view cannot listen"),
                    }
                });
            })
    }

    /// Serves until `shutdown` turns true, on the current runtime.
    pub async fn serve(self, shutdown: watch::Receiver<bool>) {
        serve(self.listener, self.state, shutdown).await
    }
}

async fn serve(
    listener: tokio::net::TcpListener,
    state: AppState,
    mut shutdown: watch::Receiver<bool>,
) {
    let app = Router::new()
        .route("/", get(index))
        .route("/app.js", get(app_js))
        .route("/ws", get(feed))
        .with_state(state);
    let stop = async move {
        while !*shutdown.borrow() {
            if shutdown.changed().await.is_err() {
                return;
            }
        }
    };
    if let Err(e) = axum::serve(listener, app)
        .with_graceful_shutdown(stop)
        .await
    {
        tracing::warn!(error = %e, "the live view stopped");
    }
}

/// The calling thread to normal scheduling at nice [`UI_NICE`]. Both only lower a thread's
/// claim, which needs no privilege; a failure leaves the thread as it was, which is logged.
#[cfg(target_os = "linux")]
fn lower_this_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain system calls on the calling thread (pid 0, its own tid).
    let (policy, nice) = unsafe {
        (
            libc::sched_setscheduler(0, libc::SCHED_OTHER, &param),
            libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, UI_NICE),
        )
    };
    if policy != 0 || nice != 0 {
        tracing::warn!(
            error = %std::io::Error::last_os_error(),
            "the live view's thread keeps the daemon's priority"
        );
    }
}

#[cfg(not(target_os = "linux"))]
fn lower_this_thread() {}

/// Whether a request may see the page or the feed: from here (its `Host` and `Origin`,
/// [`UiSettings::check_origin`]: else 403 saying why) and with the token when one is set
/// (else 401).
fn admitted(
    s: &AppState,
    q: &HashMap<String, String>,
    headers: &HeaderMap,
) -> Result<(), Response> {
    let get = |name| headers.get(name).and_then(|v| v.to_str().ok());
    if let Err(why) = s
        .settings
        .check_origin(get(header::HOST), get(header::ORIGIN))
    {
        tracing::warn!(
            host = get(header::HOST).unwrap_or(""),
            origin = get(header::ORIGIN).unwrap_or(""),
            "live view: {}",
            why.why()
        );
        return Err((StatusCode::FORBIDDEN, why.why()).into_response());
    }
    if !s.settings.admits(q.get("token").map(String::as_str)) {
        return Err((
            StatusCode::UNAUTHORIZED,
            "this view needs its token: ?token=...",
        )
            .into_response());
    }
    Ok(())
}

fn asset(body: &'static str, kind: &'static str) -> Response {
    let mut r = body.into_response();
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(kind));
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

async fn index(
    State(s): State<AppState>,
    Query(q): Query<HashMap<String, String>>,
    headers: HeaderMap,
) -> Response {
    if let Err(refused) = admitted(&s, &q, &headers) {
        return refused;
    }
    asset(INDEX_HTML, "text/html; charset=utf-8")
}

async fn app_js() -> Response {
    asset(APP_JS, "text/javascript; charset=utf-8")
}

async fn feed(
    ws: WebSocketUpgrade,
    State(s): State<AppState>,
    Query(q): Query<HashMap<String, String>>,
    headers: HeaderMap,
) -> Response {
    if let Err(refused) = admitted(&s, &q, &headers) {
        return refused;
    }
    let Ok(permit) = s.viewers.clone().try_acquire_owned() else {
        return (StatusCode::SERVICE_UNAVAILABLE, "too many viewers").into_response();
    };
    ws.on_upgrade(move |socket| async move {
        let watching = MAX_VIEWERS - s.viewers.available_permits();
        tracing::info!(watching, "live view: a viewer connected");
        watch_feed(socket, s).await;
        drop(permit);
        tracing::info!("live view: a viewer left");
    })
}

/// The room message, computed once per set of known poses (the covered volume costs a few
/// milliseconds), on a blocking thread.
async fn room_message(s: &AppState) -> Option<(usize, Arc<String>)> {
    let known = s
        .hub
        .cameras
        .iter()
        .filter(|c| c.lock().is_ok_and(|v| v.camera.is_some()))
        .count();
    if let Some(cached) = s.room.lock().ok().and_then(|r| r.clone()) {
        if cached.0 == known {
            return Some(cached);
        }
    }
    let hub = s.hub.clone();
    let (room, version) = tokio::task::spawn_blocking(move || snapshot::room(&hub))
        .await
        .ok()?;
    let text = Arc::new(serde_json::to_string(&room).ok()?);
    if let Ok(mut r) = s.room.lock() {
        *r = Some((version, text.clone()));
    }
    Some((version, text))
}

fn thumbnail_message(camera: usize, t: &super::thumbnail::Thumbnail, seq: u64) -> Vec<u8> {
    let mut b = Vec::with_capacity(16 + t.pixels.len());
    b.push(1u8);
    b.push(camera.min(255) as u8);
    b.extend_from_slice(&(t.width.min(u32::from(u16::MAX)) as u16).to_le_bytes());
    b.extend_from_slice(&(t.height.min(u32::from(u16::MAX)) as u16).to_le_bytes());
    b.extend_from_slice(&(t.factor.min(u32::from(u16::MAX)) as u16).to_le_bytes());
    b.extend_from_slice(&seq.to_le_bytes());
    b.extend_from_slice(&t.pixels);
    b
}

async fn send(socket: &mut WebSocket, m: Message) -> bool {
    matches!(
        tokio::time::timeout(SEND_TIMEOUT, socket.send(m)).await,
        Ok(Ok(()))
    )
}

async fn watch_feed(mut socket: WebSocket, s: AppState) {
    let mut tick = tokio::time::interval(STATE_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut rates = snapshot::Rates::default();
    let mut room_version = None;
    let mut thumbs_sent = vec![0u64; s.hub.cameras.len()];
    let (mut scratch, mut spare) = (Frame::new(), super::thumbnail::Thumbnail::default());
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            m = socket.recv() => match m {
                // What the page says is ignored; it only closes.
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return,
                Some(Ok(_)) => continue,
            },
        }
        if let Some((v, text)) = room_message(&s).await {
            if room_version != Some(v) {
                room_version = Some(v);
                if !send(&mut socket, Message::Text(text.as_str().into())).await {
                    return;
                }
            }
        }
        let state = snapshot::state(&s.hub, &mut rates);
        let Ok(text) = serde_json::to_string(&state) else {
            continue;
        };
        if !send(&mut socket, Message::Text(text.into())).await {
            return;
        }
        for (i, slot) in s.hub.cameras.iter().enumerate() {
            // Here, on the view's thread: the shrinking (a few frame copies' worth) is ours.
            s.hub.refresh_thumbnail(i, &mut scratch, &mut spare);
            let msg = match slot.lock() {
                Ok(v) if v.thumbnail_seq != thumbs_sent[i] && v.thumbnail.width > 0 => {
                    thumbs_sent[i] = v.thumbnail_seq;
                    thumbnail_message(i, &v.thumbnail, v.thumbnail_seq)
                }
                _ => continue,
            };
            if !send(&mut socket, Message::Binary(msg.into())).await {
                return;
            }
        }
    }
}
