//! The profile a closed-loop transit executes: the offline plan, with each
//! accepted re-plan taking over from its cut.

use crate::profile::{Profile, ProfilePoint, SampledProfile};

/// The plan, then each re-plan from its cut on (its own t = 0 at the cut).
#[derive(Debug, Clone)]
pub struct Executed {
    tf_s: f64,
    /// `(cut_s, profile)`, cuts increasing; the first at 0 is the offline plan.
    pieces: Vec<(f64, SampledProfile)>,
}

impl Executed {
    /// Starts with the offline plan.
    pub fn new(plan: SampledProfile) -> Self {
        Self {
            tf_s: plan.duration_s(),
            pieces: vec![(0.0, plan)],
        }
    }

    /// From `cut_s` on, `rest` (which lasts until tf) is executed. A cut
    /// before an earlier one's is refused: the past cannot change.
    pub fn replace_after(&mut self, cut_s: f64, rest: SampledProfile) -> Result<(), String> {
        let last = self.pieces.last().map_or(0.0, |p| p.0);
        if cut_s <= last || cut_s >= self.tf_s {
            return Err(format!(
                "a cut at {cut_s:.4} s must fall after the last one ({last:.4} s) and before tf ({:.4} s)",
                self.tf_s
            ));
        }
        self.pieces.push((cut_s, rest));
        Ok(())
    }

    /// The piece in force at `t_s` and its cut.
    pub fn piece_at(&self, t_s: f64) -> (f64, &SampledProfile) {
        let k = self.pieces.partition_point(|p| p.0 <= t_s).max(1) - 1;
        (self.pieces[k].0, &self.pieces[k].1)
    }

    /// The offline plan.
    pub fn original(&self) -> &SampledProfile {
        &self.pieces[0].1
    }

    /// Re-plans in force, `(cut_s, profile)`.
    pub fn replans(&self) -> &[(f64, SampledProfile)] {
        &self.pieces[1..]
    }
}

impl Profile for Executed {
    fn duration_s(&self) -> f64 {
        self.tf_s
    }

    fn at(&self, t_s: f64) -> ProfilePoint {
        let (cut, p) = self.piece_at(t_s);
        p.at((t_s - cut).clamp(0.0, p.duration_s()))
    }
}
