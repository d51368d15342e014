//! `events.jsonl`: the tracing output of a run as JSON lines. The CLI
//! installs [`json_layer`] once; a run points it at its file with
//! [`EventsFile::start`] and every event is written (unbuffered) as it happens.

use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Mutex};

use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::Layer;

static FILE: Mutex<Option<File>> = Mutex::new(None);
/// The live monitor the same lines go to, while a run has one.
static MONITOR: Mutex<Option<Arc<crate::monitor::Hub>>> = Mutex::new(None);

/// The file events currently go to; dropping it stops the recording.
#[derive(Debug)]
pub struct EventsFile(());

impl EventsFile {
    /// Sends events to `path` (created, or appended to).
    /// Each line also goes to `monitor`'s pages, if there is one.
    pub fn start(path: &Path, monitor: Option<Arc<crate::monitor::Hub>>) -> std::io::Result<Self> {
        let f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
        if let Ok(mut g) = FILE.lock() {
            *g = Some(f);
        }
        if let Ok(mut g) = MONITOR.lock() {
            *g = monitor;
        }
        Ok(Self(()))
    }
}

impl Drop for EventsFile {
    fn drop(&mut self) {
        if let Ok(mut g) = FILE.lock() {
            if let Some(f) = g.as_mut() {
                let _ = f.flush();
            }
            *g = None;
        }
        if let Ok(mut g) = MONITOR.lock() {
            *g = None;
        }
    }
}

/// Writes to the current events file, if any.
#[derive(Debug, Clone, Copy, Default)]
pub struct EventsWriter;

impl Write for EventsWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut g) = FILE.lock() {
            if let Some(f) = g.as_mut() {
                f.write_all(buf)?;
            }
        }
        // The file's lock is released: a page's events never hold up its writes.
        let hub = MONITOR.lock().ok().and_then(|g| g.clone());
        if let (Some(hub), Ok(line)) = (hub, std::str::from_utf8(buf)) {
            hub.publish_event(line);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> MakeWriter<'a> for EventsWriter {
    type Writer = EventsWriter;
    fn make_writer(&'a self) -> Self::Writer {
        *self
    }
}

/// A JSON layer for `events.jsonl`: tetherlab's events at info and above.
pub fn json_layer<S>() -> impl Layer<S>
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    tracing_subscriber::fmt::layer()
        .json()
        .with_current_span(false)
        .with_span_list(false)
        .with_writer(EventsWriter)
        .with_filter(tracing_subscriber::EnvFilter::new("tetherlab=info"))
}
