//! The operator's live view in a browser (`run` / `dry-run --monitor`): one
//! page with the camera and its tracked markers, θ1 and θ2 as they come, the
//! phase, L1 and the link's health, and a stop button that takes the same
//! controlled-stop path as Ctrl-C.
//!
//! The monitor is one more sink of the run's data, and it never touches the
//! run's timing: the run publishes into a [`Hub`] without ever waiting (a
//! broadcast channel of bounded length per client, whose slow readers lose
//! updates; the camera's latest frame in a watch), and the server runs on a
//! thread and runtime of its own ([`Monitor::start`]).
//!
//! Nobody else can stop a run: the server binds to localhost unless told
//! otherwise, and a stop needs the token printed in the terminal (the page
//! gets it from its URL's fragment, which no request carries) and a request
//! from the page's own origin ([`Access`]).

pub mod browse;
pub mod runs;
mod server;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::Serialize;
use tokio::sync::{broadcast, watch};

/// How many updates a client may fall behind before it loses some.
pub const CLIENT_BACKLOG: usize = 1024;

/// The camera's rate on the page [Hz] (5–10 fps is enough to watch).
pub const CAMERA_HZ: f64 = 8.0;

/// Why the monitor did not start.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    /// A non-loopback address without the flag that allows it.
    #[error(
        "--monitor {0}: not a localhost address; serving there shows the camera, the angles and the run's state to the network and accepts a stop from anyone holding the token: add --monitor-expose to do so"
    )]
    NotLocal(SocketAddr),
    /// `serve` on a non-loopback address without the flag that allows it.
    #[error(
        "--addr {0}: not a localhost address; serving there shows every run's records (camera recordings included) to the network: add --expose to do so"
    )]
    NotLocalServe(SocketAddr),
    /// The address could not be bound.
    #[error("--monitor {addr}: cannot listen there: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The server's thread or runtime could not start.
    #[error("the monitor's server could not start: {0}")]
    Start(std::io::Error),
}

/// One update on the page, as JSON (`kind` names it).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Update {
    /// The run's state and the link's health, ten times a second.
    Status(Status),
    /// One tracked frame.
    Frame {
        /// Frame number.
        frame: u64,
        /// Run time [s].
        t_s: f64,
        /// Raw θ1, θ2 [rad] (`null`: not measured in this frame).
        theta_rad: [Option<f64>; 2],
        /// The climber's and the subsatellite's pixel `[u, v]` (`null`: not found).
        markers: [Option<[f64; 2]>; 2],
        /// The frame's exposure [ms since the Unix epoch], for the page's latency.
        exposure_unix_ms: f64,
    },
    /// A new camera image is at `/camera.jpg` (at most [`CAMERA_HZ`]).
    Camera {
        /// Its frame number.
        frame: u64,
    },
    /// The plan and the model's prediction of it, on the run's time axis.
    Plan(Plan),
    /// The run is over.
    End {
        /// Its status as `summary.json` says it (`completed`, `stopped`, ...).
        status: String,
    },
}

/// The run's state and the link's health (`null` where not known yet).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Status {
    /// The phase (`connect` ... `stop`, `finished`, `aborted`).
    pub phase: String,
    /// Run time from the transit start [s].
    pub t_s: f64,
    /// L1 from telemetry [m].
    pub l1_m: f64,
    /// The live estimate of θ1, θ2 (filtered) [rad].
    pub theta_rad: Option<[f64; 2]>,
    /// Frames tracked.
    pub frames: u64,
    /// Host time since the last telemetry [ms].
    pub telemetry_age_ms: f64,
    /// Segments queued on the MCU's reel axis.
    pub reel_queue: u16,
    /// The streamer's latest wake-up between two telemetry samples [ms].
    pub jitter_ms: f64,
    /// From a frame's exposure to its estimate [ms].
    pub estimate_latency_ms: f64,
    /// The host's longest silence on the wire in the last tenth of a second [ms].
    pub host_silence_ms: Option<f64>,
    /// The longest since the link opened [ms].
    pub host_silence_max_ms: Option<f64>,
    /// Frames the host retransmitted.
    pub retransmitted: Option<u32>,
}

/// The plan on the page: the commanded L1 and the model's θ1, θ2.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Plan {
    /// Run time [s].
    pub t_s: Vec<f64>,
    /// Commanded L1 [m].
    pub l1_m: Vec<f64>,
    /// The model's θ1 and θ2 [rad].
    pub theta_rad: [Vec<f64>; 2],
}

/// The camera's latest frame on the page.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    /// Frame number.
    pub frame: u64,
    /// The frame as JPEG (the camera's own bytes where it sent JPEG).
    pub jpeg: Arc<[u8]>,
    /// The markers' pixels `[u, v]`, climber then subsatellite.
    pub markers: [Option<[f64; 2]>; 2],
    /// The frame's exposure [ms since the Unix epoch].
    pub exposure_unix_ms: f64,
}

/// Where the run publishes and the server reads; cheap to share.
#[derive(Debug)]
pub struct Hub {
    updates: broadcast::Sender<Arc<str>>,
    camera: watch::Sender<Option<Arc<CameraFrame>>>,
    camera_sent: Mutex<Option<Instant>>,
    stop: watch::Sender<bool>,
    access: Access,
    /// The run's directory, once it has one (shown on the page).
    run: Mutex<String>,
    /// What a page that connects late is sent first: the plan, the phases, the end.
    sticky: Mutex<Vec<Arc<str>>>,
}

impl Hub {
    /// A hub whose stop control takes `token`.
    pub fn new(token: String) -> Self {
        Self {
            updates: broadcast::channel(CLIENT_BACKLOG).0,
            camera: watch::channel(None).0,
            camera_sent: Mutex::new(None),
            stop: watch::channel(false).0,
            access: Access { token },
            run: Mutex::new(String::new()),
            sticky: Mutex::new(Vec::new()),
        }
    }

    /// Sends `u` to every page; never waits (a client behind by
    /// [`CLIENT_BACKLOG`] loses the oldest).
    pub fn publish(&self, u: &Update) {
        let sticky = matches!(u, Update::Plan(_) | Update::End { .. });
        if self.updates.receiver_count() == 0 && !sticky {
            return;
        }
        let Ok(json) = serde_json::to_string(u) else { return };
        let json: Arc<str> = json.into();
        if sticky {
            if let Ok(mut s) = self.sticky.lock() {
                s.push(json.clone());
            }
        }
        let _ = self.updates.send(json);
    }

    /// One of the run's log events (`events.jsonl`'s line, JSON) to every
    /// page. The phase changes (`state` events) are kept for a page that
    /// connects later, so its timeline has every phase the run went through.
    pub fn publish_event(&self, line: &str) {
        let line = line.trim_end();
        let phase = line.contains("\"message\":\"state\"");
        if !line.starts_with('{') || (self.updates.receiver_count() == 0 && !phase) {
            return;
        }
        let json: Arc<str> = format!("{{\"kind\":\"event\",\"event\":{line}}}").into();
        if phase {
            if let Ok(mut s) = self.sticky.lock() {
                s.push(json.clone());
            }
        }
        let _ = self.updates.send(json);
    }

    /// Whether a camera frame is due on the page (at most [`CAMERA_HZ`]);
    /// `true` claims the slot, so the caller should then [`Hub::camera`].
    pub fn camera_due(&self) -> bool {
        let Ok(mut last) = self.camera_sent.lock() else {
            return false;
        };
        let due = last.is_none_or(|t| t.elapsed().as_secs_f64() >= 1.0 / CAMERA_HZ);
        if due {
            *last = Some(Instant::now());
        }
        due
    }

    /// The camera's latest frame: kept for `/camera.jpg`, and announced.
    pub fn camera(&self, frame: CameraFrame) {
        let n = frame.frame;
        self.camera.send_replace(Some(Arc::new(frame)));
        self.publish(&Update::Camera { frame: n });
    }

    /// Names the run on the page.
    pub fn set_run(&self, name: &str) {
        if let Ok(mut r) = self.run.lock() {
            *r = name.to_string();
        }
    }

    /// Turns `true` when the page's stop button was pressed (with the token).
    pub fn stop_requests(&self) -> watch::Receiver<bool> {
        self.stop.subscribe()
    }

    /// The token the stop control needs.
    pub fn token(&self) -> &str {
        &self.access.token
    }
}

/// Who may stop the run: a request with the token, from the page's origin.
#[derive(Debug, Clone)]
pub struct Access {
    token: String,
}

/// Why a stop request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// No token, or a wrong one.
    Token,
    /// From a page on another origin (its `Origin` or `Sec-Fetch-Site`).
    CrossOrigin,
}

impl Access {
    /// Checks a stop request: its `X-Tetherlab-Token`, `Origin`, `Host` and
    /// `Sec-Fetch-Site` headers. A browser always sends `Origin` on a POST;
    /// a tool (curl) may leave it out, and then the token alone decides.
    pub fn check(
        &self,
        token: Option<&str>,
        origin: Option<&str>,
        host: Option<&str>,
        fetch_site: Option<&str>,
    ) -> Result<(), Refusal> {
        let same_origin = match (origin, host) {
            (Some(o), Some(h)) => o == format!("http://{h}"),
            (Some(_), None) => false,
            (None, _) => true,
        };
        if !same_origin || fetch_site.is_some_and(|s| s != "same-origin" && s != "none") {
            return Err(Refusal::CrossOrigin);
        }
        // Constant-time enough for a localhost token: compare every byte.
        let ok = token.is_some_and(|t| {
            t.len() == self.token.len() && t.bytes().zip(self.token.bytes()).fold(0, |d, (a, b)| d | (a ^ b)) == 0
        });
        if ok {
            Ok(())
        } else {
            Err(Refusal::Token)
        }
    }
}

/// A running monitor: its hub, and where the page is.
#[derive(Debug)]
pub struct Monitor {
    /// What the run publishes into.
    pub hub: Arc<Hub>,
    /// The address it listens on.
    pub addr: SocketAddr,
}

impl Monitor {
    /// Binds `addr` (a localhost one unless `expose`) and serves the page on a
    /// thread of its own with a fresh random token.
    pub fn start(addr: SocketAddr, expose: bool) -> Result<Self, MonitorError> {
        if !addr.ip().is_loopback() && !expose {
            return Err(MonitorError::NotLocal(addr));
        }
        let hub = Arc::new(Hub::new(random_token()));
        let listener = std::net::TcpListener::bind(addr).map_err(|source| MonitorError::Bind { addr, source })?;
        listener.set_nonblocking(true).map_err(MonitorError::Start)?;
        let bound = listener.local_addr().map_err(MonitorError::Start)?;
        server::spawn(listener, hub.clone()).map_err(MonitorError::Start)?;
        Ok(Self { hub, addr: bound })
    }

    /// The page's URL, with the stop control's token in its fragment.
    pub fn url(&self) -> String {
        format!("http://{}/#token={}", self.addr, self.hub.token())
    }
}

/// 128 random bits in hex; the clock's nanoseconds if the OS gives none.
fn random_token() -> String {
    let mut b = [0u8; 16];
    if getrandom::fill(&mut b).is_err() {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        b = t.to_le_bytes();
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_needs_the_token_and_the_page_s_origin() {
        let a = Access { token: "abc123".into() };
        let host = Some("127.0.0.1:8080");
        let own = Some("http://127.0.0.1:8080");
        assert_eq!(a.check(Some("abc123"), own, host, Some("same-origin")), Ok(()));
        assert_eq!(a.check(Some("abc123"), None, host, None), Ok(()), "curl with the token");
        assert_eq!(a.check(None, own, host, None), Err(Refusal::Token));
        assert_eq!(a.check(Some("abc124"), own, host, None), Err(Refusal::Token));
        assert_eq!(a.check(Some("abc12"), own, host, None), Err(Refusal::Token));
        assert_eq!(
            a.check(Some("abc123"), Some("http://evil.example"), host, None),
            Err(Refusal::CrossOrigin)
        );
        assert_eq!(
            a.check(Some("abc123"), None, host, Some("cross-site")),
            Err(Refusal::CrossOrigin)
        );
    }

    #[test]
    fn publishing_never_waits_and_a_slow_client_loses_the_oldest() {
        let hub = Hub::new("t".into());
        let mut rx = hub.updates.subscribe();
        for k in 0..(CLIENT_BACKLOG as u64 + 10) {
            hub.publish(&Update::Camera { frame: k });
        }
        assert!(matches!(rx.try_recv(), Err(broadcast::error::TryRecvError::Lagged(10))));
        let next = rx.try_recv().expect("the newest are kept");
        assert!(next.contains("\"frame\":10"), "{next}");
    }

    #[test]
    fn a_non_local_address_needs_the_expose_flag() {
        let addr: SocketAddr = "0.0.0.0:0".parse().expect("an address");
        let e = Monitor::start(addr, false).expect_err("refused");
        assert!(e.to_string().contains("--monitor-expose"), "{e}");
    }
}
