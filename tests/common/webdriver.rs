//! Headless Chromium driven over W3C WebDriver (Debian's `chromium` and
//! `chromium-driver`): the few commands the page tests need, as JSON over
//! [`super::http`].

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use super::http;

/// A chromedriver process and one browser session in it; both end on drop.
pub struct Browser {
    driver: Child,
    addr: String,
    session: String,
}

impl Browser {
    /// Starts chromedriver on a free port and a headless Chromium session
    /// with a `width`×`height` window.
    pub fn start(width: u32, height: u32) -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver runs (scripts/setup installs chromium-driver)");
        let addr = format!("127.0.0.1:{port}");
        let started = Instant::now();
        while !http::request(&addr, "GET", "/status", &[], "").is_ok_and(|r| r.text().contains("\"ready\":true")) {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "chromedriver not ready in 20 s"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                format!("--window-size={width},{height}")
            ]}
        }}});
        let mut b = Self {
            driver,
            addr,
            session: String::new(),
        };
        let v = b.call("POST", "/session", &caps);
        b.session = v["sessionId"].as_str().expect("a session id").to_string();
        b
    }

    /// Opens `url`.
    pub fn open(&self, url: &str) {
        self.command("POST", "url", &json!({ "url": url }));
    }

    /// Runs `script` (a function body; `return` gives the value) in the page.
    pub fn eval(&self, script: &str) -> Value {
        self.command("POST", "execute/sync", &json!({ "script": script, "args": [] }))
    }

    /// Polls `script` every 50 ms until it returns true; panics with `what` after `patience`.
    pub fn wait_until(&self, script: &str, what: &str, patience: Duration) {
        let started = Instant::now();
        while self.eval(script) != Value::Bool(true) {
            assert!(started.elapsed() < patience, "{what}: not within {patience:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Clicks the element `css` selects.
    pub fn click(&self, css: &str) {
        let e = self.command("POST", "element", &json!({"using": "css selector", "value": css}));
        let id = e
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("no element {css}: {e}"))
            .to_string();
        self.command("POST", &format!("element/{id}/click"), &json!({}));
    }

    /// The window as PNG.
    pub fn screenshot_png(&self) -> Vec<u8> {
        use base64::Engine;
        let v = self.command("GET", "screenshot", &Value::Null);
        base64::engine::general_purpose::STANDARD
            .decode(v.as_str().expect("base64"))
            .expect("valid base64")
    }

    fn command(&self, method: &str, path: &str, body: &Value) -> Value {
        self.call(method, &format!("/session/{}/{path}", self.session), body)
    }

    fn call(&self, method: &str, path: &str, body: &Value) -> Value {
        let text = if body.is_null() {
            String::new()
        } else {
            body.to_string()
        };
        let r = http::request(&self.addr, method, path, &[("Content-Type", "application/json")], &text)
            .unwrap_or_else(|e| panic!("chromedriver {method} {path}: {e}"));
        let v: Value = serde_json::from_slice(&r.body).unwrap_or_else(|e| panic!("{path}: {e}: {}", r.text()));
        assert!(r.status == 200, "chromedriver {method} {path}: {} {v}", r.status);
        v["value"].clone()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = http::request(&self.addr, "DELETE", &format!("/session/{}", self.session), &[], "");
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}
