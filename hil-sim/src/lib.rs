//! The software rig: simulated firmware and physics that a dry run talks to
//! over a real pseudo-terminal. Not written yet; it will build on the shared
//! dynamics in `tetherlab::dynamics`.
