//! `tetherlab serve RUNS_DIR`: a read-only web page of the runs and
//! campaigns under a directory. Only `GET` routes exist (axum answers any
//! other method with 405), and only a run's or a campaign's own files are
//! served ([`super::runs::file_of`]).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;

use super::runs::{self, BrowseError};
use super::MonitorError;

const BROWSE_HTML: &str = include_str!("assets/browse.html");
const BROWSE_JS: &str = include_str!("assets/browse.js");

/// One of its files.
#[derive(Debug, Deserialize)]
struct FileQuery {
    id: String,
    name: String,
}

/// One frame of its recording.
#[derive(Debug, Deserialize)]
struct FrameQuery {
    id: String,
    k: usize,
}

/// A bound, not yet serving, browser of `root`.
#[derive(Debug)]
pub struct Browser {
    listener: std::net::TcpListener,
    root: Arc<PathBuf>,
    /// Where it listens.
    pub addr: SocketAddr,
}

impl Browser {
    /// Binds `addr` (a localhost one unless `expose`) to browse `root`.
    pub fn bind(addr: SocketAddr, expose: bool, root: PathBuf) -> Result<Self, MonitorError> {
        if !addr.ip().is_loopback() && !expose {
            return Err(MonitorError::NotLocalServe(addr));
        }
        let listener = std::net::TcpListener::bind(addr).map_err(|source| MonitorError::Bind { addr, source })?;
        listener.set_nonblocking(true).map_err(MonitorError::Start)?;
        let addr = listener.local_addr().map_err(MonitorError::Start)?;
        Ok(Self {
            listener,
            root: Arc::new(root),
            addr,
        })
    }

    /// Serves until the process ends.
    pub async fn serve(self) -> std::io::Result<()> {
        let l = tokio::net::TcpListener::from_std(self.listener)?;
        axum::serve(l, router(self.root)).await
    }
}

fn router(root: Arc<PathBuf>) -> Router {
    Router::new()
        .route(
            "/",
            get(|| async { ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], BROWSE_HTML) }),
        )
        .route(
            "/browse.js",
            get(|| async { ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], BROWSE_JS) }),
        )
        .route(
            "/markers.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    super::server::MARKERS_JS,
                )
            }),
        )
        .route("/api/catalogue", get(catalogue))
        .route("/api/file", get(file))
        .route("/api/frame", get(frame))
        .with_state(root)
}

async fn catalogue(State(root): State<Arc<PathBuf>>) -> Response {
    let c = tokio::task::spawn_blocking(move || runs::scan(&root)).await;
    match c {
        Ok(c) => Json(c).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

async fn file(State(root): State<Arc<PathBuf>>, Query(q): Query<FileQuery>) -> Response {
    let path = match runs::file_of(&root, &q.id, &q.name) {
        Ok(p) => p,
        Err(e) => return refused(&e),
    };
    let kind = match path.extension().and_then(|e| e.to_str()) {
        Some("png") => "image/png",
        Some("json") => "application/json",
        _ => "text/plain; charset=utf-8",
    };
    let shown = path.display().to_string();
    match tokio::task::spawn_blocking(move || std::fs::read(path)).await {
        Ok(Ok(bytes)) => ([(header::CONTENT_TYPE, kind)], bytes).into_response(),
        Ok(Err(e)) => (StatusCode::INTERNAL_SERVER_ERROR, format!("{shown}: {e}")).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

async fn frame(State(root): State<Arc<PathBuf>>, Query(q): Query<FrameQuery>) -> Response {
    let f = tokio::task::spawn_blocking(move || runs::frame(&root, &q.id, q.k)).await;
    let f = match f {
        Ok(Ok(f)) => f,
        Ok(Err(e)) => return refused(&e),
        Err(e) => return (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    };
    let (n, t_s) = f
        .frame
        .map_or((String::new(), String::new()), |(n, t)| (n.to_string(), t.to_string()));
    let markers = serde_json::to_string(&f.markers).unwrap_or_default();
    (
        [
            (header::CONTENT_TYPE, "image/jpeg".to_string()),
            (header::HeaderName::from_static("x-frame"), n),
            (header::HeaderName::from_static("x-t-s"), t_s),
            (header::HeaderName::from_static("x-markers"), markers),
            (header::HeaderName::from_static("x-frames"), f.frames.to_string()),
        ],
        f.jpeg,
    )
        .into_response()
}

fn refused(e: &BrowseError) -> Response {
    (StatusCode::NOT_FOUND, e.to_string()).into_response()
}
