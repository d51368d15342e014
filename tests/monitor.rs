//! The live monitor's server over real HTTP on localhost (issue 24): the
//! page and its assets come from the binary, updates arrive as server-sent
//! events (the plan first for a late page), a stalled client loses updates
//! while publishing goes on, and a stop needs the printed token and the
//! page's own origin.
//!
//! And, left out of the README's test command (a real-time run and a
//! browser; CI runs them as a step of their own,
//! `cargo test --release --test monitor -- --ignored --nocapture --test-threads 1`),
//! issue 24's acceptance in headless Chromium (Debian's `chromium` and
//! `chromium-driver`) over WebDriver:
//! - The monitor of a real-time dry-run: the page connects, the phase
//!   reaches Transit, the angle plot receives data, the camera image
//!   changes; stops without the token or from another origin are refused
//!   and the run goes on; a screenshot; the stop button ends the run
//!   `stopped` with its records complete. From a frame's exposure to its
//!   markers drawn on the page, p50 / p99 are printed and p99 < 250 ms.
//! - `tetherlab serve` on that run directory: the run listed as stopped,
//!   its figures, summary and events shown, its recording played with the
//!   tracked markers; a small campaign's table and figure; a screenshot;
//!   nothing but GET answered.
//! - A closed-loop dry-run: each re-plan on the page as it is put in force
//!   or dropped, as many as `summary.json` counts.
//!
//! Screenshots go to `target/screenshots/`; with `TETHERLAB_SCREENSHOTS=docs`
//! they replace `docs/monitor.png` and `docs/serve.png` (the README's).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::webdriver::Browser;
use common::{http, summary, Stderr};
use tetherlab::monitor::{CameraFrame, Monitor, Plan, Status, Update};

fn monitor() -> (Monitor, String) {
    let m = Monitor::start("127.0.0.1:0".parse().expect("addr"), false).expect("starts");
    let addr = m.addr.to_string();
    (m, addr)
}

#[test]
fn a_stop_needs_the_token_and_the_page_s_own_origin() {
    let (m, addr) = monitor();
    let stop = m.hub.stop_requests();
    let token = m.hub.token().to_string();
    let own = format!("http://{addr}");
    let post = |headers: &[(&str, &str)]| {
        let r = http::request(&addr, "POST", "/stop", headers, "").expect("answers");
        (r.status, r.text())
    };
    let refused = [
        (vec![], "no token"),
        (vec![("X-Tetherlab-Token", "0123")], "a wrong token"),
        (vec![("Origin", own.as_str())], "the page's origin without the token"),
        (
            vec![("X-Tetherlab-Token", token.as_str()), ("Origin", "http://evil.example")],
            "another origin",
        ),
        (
            vec![("X-Tetherlab-Token", token.as_str()), ("Origin", "http://localhost:1")],
            "another port on localhost",
        ),
        (
            vec![("X-Tetherlab-Token", token.as_str()), ("Sec-Fetch-Site", "cross-site")],
            "a cross-site fetch",
        ),
    ];
    for (headers, what) in &refused {
        let (status, text) = post(headers);
        assert_eq!(status, 403, "{what}: {text}");
        assert!(text.contains("refused"), "{what}: {text}");
        assert!(!*stop.borrow(), "{what} stopped the run");
    }
    let get = http::request(&addr, "GET", "/stop", &[("X-Tetherlab-Token", &token)], "").expect("answers");
    assert_eq!(get.status, 405, "a GET is not a stop");
    assert!(!*stop.borrow());
    let (status, text) = post(&[
        ("X-Tetherlab-Token", &token),
        ("Origin", &own),
        ("Sec-Fetch-Site", "same-origin"),
    ]);
    assert_eq!(status, 202, "{text}");
    assert!(*stop.borrow(), "the page's stop with the token stops the run");
}

#[test]
fn the_page_and_its_assets_come_from_the_binary_and_fetch_nothing_elsewhere() {
    let (_m, addr) = monitor();
    let page = http::request(&addr, "GET", "/", &[], "").expect("page");
    assert_eq!(page.status, 200);
    let html = page.text();
    for asset in ["/monitor.js", "/uPlot.iife.min.js", "/uPlot.min.css"] {
        assert!(html.contains(asset), "{asset} not on the page");
        let r = http::request(&addr, "GET", asset, &[], "").expect("asset");
        assert_eq!(r.status, 200, "{asset}");
        assert!(r.body.len() > 1000, "{asset}: {} bytes", r.body.len());
        assert!(!r.text().contains("https://cdn"), "{asset} fetches from a CDN");
    }
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"), "{html}");
    let camera = http::request(&addr, "GET", "/camera.jpg", &[], "").expect("camera");
    assert_eq!(camera.status, 404, "no frame yet");
}

#[test]
fn updates_stream_to_every_page_and_a_late_page_gets_the_plan_first() {
    let (m, addr) = monitor();
    m.hub.set_run("runs/x");
    m.hub.publish(&Update::Plan(Plan {
        t_s: vec![0.0, 1.0],
        l1_m: vec![0.04, 0.36],
        theta_rad: [vec![0.0, 0.1], vec![0.0, -0.1]],
    }));
    let mut early = http::event_stream(&addr, "/events").expect("events");
    assert_eq!(early.next_event().expect("hello"), ("hello".into(), "runs/x".into()));
    assert!(early.next_event().expect("plan").1.contains("\"kind\":\"plan\""));
    let status = Status {
        phase: "transit".into(),
        frames: 7,
        ..Status::default()
    };
    m.hub.publish(&Update::Status(status));
    m.hub.camera(CameraFrame {
        frame: 12,
        jpeg: vec![0xff, 0xd8, 0xff, 0xd9].into(),
        markers: [Some([1.0, 2.0]), None],
        exposure_unix_ms: 1.0,
    });
    let (_, s) = early.next_event().expect("status");
    let v: serde_json::Value = serde_json::from_str(&s).expect("json");
    assert_eq!(
        (v["kind"].as_str(), v["phase"].as_str(), v["frames"].as_u64()),
        (Some("status"), Some("transit"), Some(7))
    );
    assert!(early.next_event().expect("camera").1.contains("\"frame\":12"));
    let jpeg = http::request(&addr, "GET", "/camera.jpg", &[], "").expect("camera");
    assert_eq!((jpeg.status, jpeg.header("x-frame")), (200, Some("12")));
    assert_eq!(jpeg.header("x-markers"), Some("[[1.0,2.0],null]"));
    assert_eq!(jpeg.body, [0xff, 0xd8, 0xff, 0xd9]);
    m.hub.publish(&Update::End {
        status: "stopped".into(),
    });
    let mut late = http::event_stream(&addr, "/events").expect("events");
    late.next_event().expect("hello");
    assert!(late.next_event().expect("plan").1.contains("\"kind\":\"plan\""));
    assert!(late.next_event().expect("end").1.contains("\"status\":\"stopped\""));
}

#[test]
fn a_stalled_page_loses_updates_and_publishing_goes_on() {
    let (m, addr) = monitor();
    m.hub.set_run("runs/stalled");
    let mut stalled = http::event_stream(&addr, "/events").expect("events");
    stalled.next_event().expect("hello");
    // Far more than the socket's buffers and the client's backlog hold;
    // publishing would hang here if it waited for the page.
    let n = 100_000u64;
    for k in 0..n {
        m.hub.publish(&Update::Status(Status {
            phase: "transit".into(),
            frames: k,
            ..Status::default()
        }));
    }
    let mut lagged = 0u64;
    let mut last = 0u64;
    while last + 1 < n {
        let (event, data) = stalled.next_event().expect("an event");
        if event == "lagged" {
            lagged += data.parse::<u64>().expect("a count");
        } else {
            let v: serde_json::Value = serde_json::from_str(&data).expect("json");
            last = v["frames"].as_u64().expect("frames");
        }
    }
    assert!(lagged > 0, "the stalled page was told what it lost");
    assert_eq!(last, n - 1, "and it gets the newest");
}

#[test]
#[ignore = "a real-time dry-run watched in headless Chromium: CI runs it as a step of its own"]
fn the_monitor_in_a_browser_during_a_dry_run_and_serve_on_its_directory() {
    let tmp = tempfile::tempdir().expect("tmp");
    let runs = tmp.path().join("runs");
    let (child, stderr, url) = monitored_dry_run(tmp.path(), 2.0, "monitor", &[]);
    let browser = Browser::start(1400, 1000);
    browser.open(&url);
    watch_the_run(&browser, &host_of(&url));
    let latency = press_stop_and_wait(&browser);
    let out = child.wait_with_output().expect("exits");
    let dir = common::run_dir(&out);
    records_complete(&dir);
    report_latency(&latency);
    drop(stderr);
    serve_the_runs(&browser, &runs);
}

#[test]
#[ignore = "a real-time closed-loop dry-run watched in headless Chromium: CI runs it as a step of its own"]
fn the_closed_loop_s_re_plans_reach_the_page_as_they_are_accepted_or_dropped() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (child, _stderr, url) = monitored_dry_run(tmp.path(), 0.5, "replans", &["--closed-loop"]);
    let browser = Browser::start(1400, 1000);
    browser.open(&url);
    browser.wait_until(
        "return window.monitor.connected === true",
        "the page connects",
        Duration::from_secs(30),
    );
    let before = browser.eval("return window.monitor.phase;");
    assert!(
        before != "transit" && before != "observe",
        "connected before the transit: {before}"
    );
    browser.wait_until(
        "return window.monitor.ended !== null",
        "the run's end",
        Duration::from_secs(120),
    );
    let out = child.wait_with_output().expect("exits");
    let s = summary(&common::run_dir(&out));
    let c = &s["closed_loop"];
    let replans = browser.eval("return window.monitor.replans;");
    let replans = replans.as_array().expect("re-plans");
    let accepted = replans.iter().filter(|r| r["accepted"] == true).count() as u64;
    println!(
        "closed loop on the page: {} re-plans, {accepted} in force; summary: {c}",
        replans.len()
    );
    assert!(c["replans"].as_u64() > Some(0), "{c}");
    assert_eq!(
        Some(replans.len() as u64),
        c["replans"].as_u64(),
        "every re-plan on the page"
    );
    assert_eq!(Some(accepted), c["accepted"].as_u64(), "those in force as such");
    let listed = browser.eval("return document.getElementById('replans').children.length;");
    assert_eq!(listed.as_u64(), Some(replans.len() as u64), "listed on the page");
}

/// The page sees the run: connected, plan, Transit, angles, camera, health.
fn watch_the_run(b: &Browser, addr: &str) {
    let long = Duration::from_secs(60);
    b.wait_until("return window.monitor.connected === true", "the page connects", long);
    b.wait_until(
        "return window.monitor.plan > 100",
        "the plan and the model's prediction",
        long,
    );
    b.wait_until(
        "return window.monitor.phase === 'transit'",
        "the phase reaches Transit",
        long,
    );
    b.wait_until(
        "return window.monitor.status && window.monitor.status.t_s > 2.0",
        "two seconds into the transit",
        Duration::from_secs(20),
    );
    let plotted = b.eval(
        "const d = window.monitor.charts.angles.data; \
         return [d[3].filter(v => v != null).length, d[5].filter(v => v != null).length, \
                 window.monitor.charts.l1.data[2].filter(v => v != null).length];",
    );
    let counts: Vec<u64> = plotted
        .as_array()
        .expect("counts")
        .iter()
        .filter_map(|v| v.as_u64())
        .collect();
    assert!(
        counts.len() == 3 && counts.iter().all(|&n| n > 10),
        "raw θ1, live θ1, L1 plotted: {plotted}"
    );
    let camera = b.eval(
        "return [window.monitor.cameraFrames, document.getElementById('camera').naturalWidth, window.monitor.markersDrawn];",
    );
    assert!(camera[0].as_u64() >= Some(5), "the camera image changes: {camera}");
    assert_eq!(camera[1].as_u64(), Some(640), "the camera image is shown: {camera}");
    assert!(camera[2].as_u64() >= Some(20), "markers drawn: {camera}");
    let phases = b.eval("return window.monitor.phases;");
    for p in ["spinup", "release", "transit"] {
        assert!(
            phases.as_array().expect("phases").iter().any(|x| x == p),
            "{p} on the timeline: {phases}"
        );
    }
    let health = b.eval("return document.getElementById('health').innerText;");
    let health = health.as_str().unwrap_or("");
    assert!(health.contains("host silence") && health.contains("ms"), "{health}");
    refused_stops(b, addr);
    save_screenshot(b, "monitor.png");
}

/// Stops without the token, or with it from another origin, are refused; the run goes on.
fn refused_stops(b: &Browser, addr: &str) {
    // The page's own origin, without the token (a fetch from the page itself).
    b.eval("window.__probe = null; fetch('/stop', {method: 'POST'}).then(r => { window.__probe = r.status; }); return true;");
    b.wait_until(
        "return window.__probe !== null",
        "the page's tokenless stop answered",
        Duration::from_secs(5),
    );
    assert_eq!(
        b.eval("return window.__probe;").as_u64(),
        Some(403),
        "a stop without the token"
    );
    let token = b.eval("return new URLSearchParams(location.hash.slice(1)).get('token');");
    let token = token.as_str().expect("the token in the page's URL");
    let cross = http::request(
        addr,
        "POST",
        "/stop",
        &[("X-Tetherlab-Token", token), ("Origin", "http://evil.example")],
        "",
    )
    .expect("answers");
    assert_eq!(cross.status, 403, "a cross-origin stop: {}", cross.text());
    let none = http::request(addr, "POST", "/stop", &[], "").expect("answers");
    assert_eq!(none.status, 403, "a stop without the token: {}", none.text());
    std::thread::sleep(Duration::from_millis(300));
    let phase = b.eval("return window.monitor.phase;");
    assert!(
        phase == "transit" || phase == "observe",
        "the run goes on after refused stops: {phase}"
    );
}

/// Presses the page's stop; returns the exposure-to-markers latencies [ms].
fn press_stop_and_wait(b: &Browser) -> Vec<f64> {
    b.click("#stop");
    b.wait_until(
        "return window.monitor.stopAnswer === 202",
        "the stop accepted",
        Duration::from_secs(5),
    );
    b.wait_until(
        "return window.monitor.ended !== null",
        "the run's end on the page",
        Duration::from_secs(60),
    );
    assert_eq!(b.eval("return window.monitor.ended;"), "stopped");
    let v = b.eval("return window.monitor.markerLatencyMs;");
    v.as_array()
        .expect("latencies")
        .iter()
        .filter_map(|x| x.as_f64())
        .collect()
}

/// A stopped run's records: complete up to the stop, consistent with each other.
fn records_complete(dir: &Path) {
    let s = summary(dir);
    assert_eq!(s["status"], "stopped", "{s}");
    assert_eq!(s["abort"]["kind"], "operator", "{s}");
    assert_eq!(s["abort"]["from"], "monitor", "{s}");
    let rows = |name: &str| {
        let mut r = csv::Reader::from_path(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut n = 0;
        for rec in r.records() {
            rec.unwrap_or_else(|e| panic!("{name}: {e}"));
            n += 1;
        }
        n
    };
    let frames = rows("frame_times.csv");
    assert!(frames > 60, "{frames} frames");
    assert_eq!(rows("tracking.csv"), frames, "every recorded frame tracked");
    assert_eq!(rows("truth.csv"), frames, "and its truth");
    assert_eq!(s["camera"]["frames"].as_u64(), Some(frames as u64));
    let mut avi = tetherlab::vision::avi::MjpegAvi::open(&dir.join("video.avi")).expect("video");
    let mut n = 0;
    while avi.next_jpeg().expect("a frame").is_some() {
        n += 1;
    }
    assert_eq!(n, frames, "video.avi holds every frame");
    assert!(rows("telemetry.csv") > 100);
    let events = std::fs::read_to_string(dir.join("events.jsonl")).expect("events");
    assert!(events
        .lines()
        .all(|l| serde_json::from_str::<serde_json::Value>(l).is_ok()));
    assert!(
        events.contains("stop from the monitor's page"),
        "the stop is in the events"
    );
    assert!(dir.join("angles.png").is_file(), "the figure");
}

fn report_latency(ms: &[f64]) {
    let mut v = ms.to_vec();
    v.sort_by(f64::total_cmp);
    assert!(v.len() > 50, "{} frames' markers drawn", v.len());
    let q = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    println!(
        "exposure to markers drawn on the page: {} frames, p50 {:.1} / p99 {:.1} / max {:.1} ms",
        v.len(),
        q(0.5),
        q(0.99),
        v[v.len() - 1]
    );
    assert!(q(0.99) < 250.0, "p99 {:.1} ms", q(0.99));
}

/// `tetherlab serve` on the runs: the run, its figures, summary, events and
/// recording; a small campaign beside it, its table and figure.
fn serve_the_runs(b: &Browser, runs: &Path) {
    let campaign = runs.join("campaign-small");
    let out = common::tetherlab(&[
        "campaign",
        "--draws",
        "2",
        "--case",
        "descent-0.6",
        "--out",
        campaign.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut serve = Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .arg("serve")
        .arg(runs)
        .args(["--addr", "127.0.0.1:0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("serve starts");
    let stderr = Stderr::of(&mut serve);
    let url = printed_url(&stderr, "serve: http://");
    let addr = host_of(&url);
    let _kill = KillOnDrop(serve);
    b.open(&url);
    let long = Duration::from_secs(20);
    b.wait_until("return window.browse.runs === 1", "the run listed", long);
    assert!(b
        .eval("return document.querySelector('#runs tbody').innerText;")
        .as_str()
        .is_some_and(|t| t.contains("monitor") && t.contains("stopped")));
    b.click("#runs tbody tr");
    b.wait_until(
        "return window.browse.summary !== null && window.browse.events > 10",
        "summary and events",
        long,
    );
    b.wait_until("return window.browse.figures >= 1", "the figure loads", long);
    b.wait_until("return window.browse.framesShown >= 5", "the recording plays", long);
    let first = b.eval("return window.browse.lastFrame;");
    b.wait_until(
        &format!("return window.browse.lastFrame !== {first};"),
        "the recording's frames change",
        long,
    );
    assert_eq!(b.eval("return window.browse.summary.status;"), "stopped");
    save_screenshot(b, "serve.png");
    b.wait_until("return window.browse.campaigns === 1", "the campaign listed", long);
    b.click("#campaigns a");
    b.wait_until(
        "return window.browse.selected === 'campaign-small' && window.browse.figures >= 1",
        "the campaign's figure",
        long,
    );
    let rows = b.eval("return document.querySelectorAll('#detail table tr').length;");
    assert!(
        rows.as_u64() >= Some(5),
        "the campaign's table: header and four strategies: {rows}"
    );
    for (method, path) in [("POST", "/api/catalogue"), ("PUT", "/api/file"), ("DELETE", "/")] {
        let r = http::request(&addr, method, path, &[], "").expect("answers");
        assert_eq!(r.status, 405, "{method} {path}: serve is read-only");
    }
}

/// A real-time dry-run of the paper rig (a 3.6 s descent, `observe_orbits`
/// of observation) in `dir`, serving its monitor on a free port: the child,
/// its stderr and the page's URL.
fn monitored_dry_run(dir: &Path, observe_orbits: f64, name: &str, extra: &[&str]) -> (Child, Stderr, String) {
    let cfg = common::short_config(dir, observe_orbits);
    let profile = common::descent(dir, 3.6);
    let mut cmd = common::dry_run_command(&cfg, &profile, &dir.join("runs"), name);
    cmd.args(extra).args(["--monitor", "127.0.0.1:0"]);
    let mut child = cmd.spawn().expect("dry-run starts");
    let stderr = Stderr::of(&mut child);
    let url = printed_url(&stderr, "monitor: http://");
    (child, stderr, url)
}

/// `host:port` of an `http://host:port/...` URL.
fn host_of(url: &str) -> String {
    url.trim_start_matches("http://")
        .split('/')
        .next()
        .expect("host")
        .to_string()
}

fn printed_url(stderr: &Stderr, prefix: &str) -> String {
    stderr.wait_for(prefix, Duration::from_secs(30));
    let text = stderr.text();
    let line = text.lines().find(|l| l.starts_with(prefix)).expect("the line");
    line.split_whitespace().nth(1).expect("the URL").to_string()
}

fn save_screenshot(b: &Browser, name: &str) {
    let png = b.screenshot_png();
    assert!(png.starts_with(b"\x89PNG"), "a PNG");
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = match std::env::var("TETHERLAB_SCREENSHOTS").as_deref() {
        Ok("docs") => repo.join("docs"),
        _ => repo.join("target/screenshots"),
    };
    std::fs::create_dir_all(&dir).expect("dir");
    std::fs::write(dir.join(name), &png).expect("write");
    println!("screenshot: {}", dir.join(name).display());
}

struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
