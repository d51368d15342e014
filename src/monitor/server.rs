//! The monitor's HTTP server (axum): the page and its assets (inside the
//! binary), the updates as server-sent events, the camera's latest frame,
//! and the stop control.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use futures_util::Stream;
use tokio::sync::broadcast::error::RecvError;

use super::{Hub, Refusal};

const INDEX_HTML: &str = include_str!("assets/index.html");
/// The tracked markers over an image: both pages draw them alike.
pub(super) const MARKERS_JS: &str = include_str!("assets/markers.js");
const MONITOR_JS: &str = include_str!("assets/monitor.js");
const UPLOT_JS: &str = include_str!("assets/uPlot.iife.min.js");
const UPLOT_CSS: &str = include_str!("assets/uPlot.min.css");

/// Serves `hub` on `listener` from a thread with a runtime of its own, so
/// that no client's work shares a worker with the run.
pub(super) fn spawn(listener: std::net::TcpListener, hub: Arc<Hub>) -> std::io::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    std::thread::Builder::new().name("monitor".into()).spawn(move || {
        rt.block_on(async move {
            match tokio::net::TcpListener::from_std(listener) {
                Ok(l) => {
                    if let Err(e) = axum::serve(l, router(hub)).await {
                        tracing::warn!(error = %e, "the monitor's server stopped");
                    }
                }
                Err(e) => tracing::warn!(error = %e, "the monitor's server could not start"),
            }
        });
    })?;
    Ok(())
}

fn router(hub: Arc<Hub>) -> Router {
    Router::new()
        .route("/", get(|| async { asset("text/html; charset=utf-8", INDEX_HTML) }))
        .route(
            "/monitor.js",
            get(|| async { asset("text/javascript; charset=utf-8", MONITOR_JS) }),
        )
        .route(
            "/uPlot.iife.min.js",
            get(|| async { asset("text/javascript; charset=utf-8", UPLOT_JS) }),
        )
        .route(
            "/uPlot.min.css",
            get(|| async { asset("text/css; charset=utf-8", UPLOT_CSS) }),
        )
        .route(
            "/markers.js",
            get(|| async { asset("text/javascript; charset=utf-8", MARKERS_JS) }),
        )
        .route("/events", get(events))
        .route("/camera.jpg", get(camera))
        .route("/stop", post(stop))
        .with_state(hub)
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

/// The updates as they come, after the run's name and what a late page
/// missed (the plan, the end); a client that falls behind is told how many
/// it lost.
async fn events(State(hub): State<Arc<Hub>>) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let rx = hub.updates.subscribe();
    let run = hub.run.lock().map(|r| r.clone()).unwrap_or_default();
    let mut first = vec![Event::default().event("hello").data(run)];
    if let Ok(s) = hub.sticky.lock() {
        first.extend(s.iter().map(|j| Event::default().data(&**j)));
    }
    first.reverse();
    let stream = futures_util::stream::unfold((first, rx), |(mut first, mut rx)| async move {
        if let Some(e) = first.pop() {
            return Some((Ok(e), (first, rx)));
        }
        let event = match rx.recv().await {
            Ok(json) => Event::default().data(&*json),
            Err(RecvError::Lagged(n)) => Event::default().event("lagged").data(n.to_string()),
            Err(RecvError::Closed) => return None,
        };
        Some((Ok(event), (first, rx)))
    });
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(5)))
}

/// The camera's latest frame; its number and markers in headers.
async fn camera(State(hub): State<Arc<Hub>>) -> Response {
    let latest = hub.camera.borrow().clone();
    let Some(f) = latest else {
        return (StatusCode::NOT_FOUND, "no camera frame yet").into_response();
    };
    let markers = serde_json::to_string(&f.markers).unwrap_or_default();
    (
        [
            (header::CONTENT_TYPE, "image/jpeg".to_string()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            (header::HeaderName::from_static("x-frame"), f.frame.to_string()),
            (header::HeaderName::from_static("x-markers"), markers),
            (
                header::HeaderName::from_static("x-exposure-unix-ms"),
                format!("{:.1}", f.exposure_unix_ms),
            ),
        ],
        f.jpeg.to_vec(),
    )
        .into_response()
}

/// The stop button: the same controlled stop as Ctrl-C, for the token holder on the page's origin.
async fn stop(State(hub): State<Arc<Hub>>, headers: HeaderMap) -> Response {
    let h = |name: &str| headers.get(name).and_then(|v| v.to_str().ok());
    match hub
        .access
        .check(h("x-tetherlab-token"), h("origin"), h("host"), h("sec-fetch-site"))
    {
        Ok(()) => {
            tracing::warn!("stop from the monitor's page: controlled stop (reel halts, table ramps down)");
            hub.stop.send_replace(true);
            (StatusCode::ACCEPTED, "controlled stop requested").into_response()
        }
        Err(Refusal::Token) => {
            tracing::warn!("a stop without the monitor's token was refused");
            (StatusCode::FORBIDDEN, "stop refused: the token is missing or wrong").into_response()
        }
        Err(Refusal::CrossOrigin) => {
            tracing::warn!(origin = ?h("origin"), "a stop from another origin was refused");
            (StatusCode::FORBIDDEN, "stop refused: not from the monitor's own page").into_response()
        }
    }
}
