//! The timed-action queue: outputs that must change at a moment of the
//! motion (clamp release, driver enable), kept sorted by their clock.

use firmware_protocol::message::Action;

use crate::config::MAX_ACTIONS;

/// A scheduled action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Scheduled {
    pub clock: u64,
    pub action: Action,
}

/// Actions waiting for their clock, earliest first (ties in arrival order).
#[derive(Debug, Clone, Default)]
pub(crate) struct Actions {
    waiting: heapless::Vec<Scheduled, MAX_ACTIONS>,
}

impl Actions {
    /// Inserts `s`; `Err` when full.
    pub fn push(&mut self, s: Scheduled) -> Result<(), Scheduled> {
        let at = self
            .waiting
            .iter()
            .position(|w| w.clock > s.clock)
            .unwrap_or(self.waiting.len());
        self.waiting.insert(at, s)
    }

    /// Actions waiting: each will report `ActionRan` when it runs.
    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    pub fn next_due(&self) -> Option<u64> {
        self.waiting.first().map(|s| s.clock)
    }

    pub fn pop(&mut self) -> Option<Scheduled> {
        (!self.waiting.is_empty()).then(|| self.waiting.remove(0))
    }

    /// Drops every waiting `action`.
    pub fn cancel(&mut self, action: Action) {
        self.waiting.retain(|w| w.action != action);
    }

    pub fn clear(&mut self) {
        self.waiting.clear();
    }
}
