//! The live monitor's server over real HTTP on localhost (issue 24): the
//! page and its assets come from the binary, updates arrive as server-sent
//! events (the plan first for a late page), a stalled client loses updates
//! while publishing goes on, and a stop needs the printed token and the
//! page's own origin. The page in a browser during a dry-run is
//! `tests/monitor_browser.rs`.

mod common;

use common::http;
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
