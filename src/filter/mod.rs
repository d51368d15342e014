//! Filtering of measured angle series.
//!
//! - [`LowPass`]: Butterworth low-pass as second-order sections, applied
//!   forward and backward exactly as `scipy.signal.sosfiltfilt` (odd padding,
//!   steady-state initial conditions), via the sci-rs crate. Zero phase, so
//!   it is for recordings (replay, end of run), not for live display.
//! - [`LiveEstimator`]: a causal constant-velocity Kalman filter, **live display only**.

mod live;

pub use live::LiveEstimator;

use sci_rs::signal::filter::design::{butter_dyn, DigitalFilter, FilterBandType, FilterOutputType, Sos};
use sci_rs::signal::filter::sosfiltfilt_dyn;

/// A filter that cannot be designed or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// Order, cutoff or sample rate out of range.
    #[error("filter design: {0}")]
    Design(String),
    /// The series is too short for the forward-backward padding.
    #[error("{len} samples are too few for forward-backward filtering: more than {pad} needed")]
    TooShort {
        /// Samples given.
        len: usize,
        /// Padding length of the filter (scipy's `padlen`).
        pad: usize,
    },
}

/// A zero-phase Butterworth low-pass filter.
#[derive(Debug, Clone)]
pub struct LowPass {
    /// Filter order.
    pub order: usize,
    /// Cutoff frequency [Hz].
    pub cutoff_hz: f64,
    /// Sample rate [Hz].
    pub sample_rate_hz: f64,
    sos: Vec<Sos<f64>>,
}

/// A series with gaps after filtering each gap-free run on its own.
#[derive(Debug, Clone, PartialEq)]
pub struct GappyOutput {
    /// Filtered values; `None` where the input had a gap or the run was too short to filter.
    pub values: Vec<Option<f64>>,
    /// Which samples were filtered.
    pub filtered: Vec<bool>,
}

impl LowPass {
    /// Designs an `order`-th order Butterworth low-pass with cutoff `cutoff_hz` at `sample_rate_hz`.
    pub fn butterworth(order: usize, cutoff_hz: f64, sample_rate_hz: f64) -> Result<Self, FilterError> {
        if !(1..=12).contains(&order) {
            return Err(FilterError::Design(format!("order must be 1..=12, got {order}")));
        }
        if !(sample_rate_hz > 0.0 && sample_rate_hz.is_finite()) {
            return Err(FilterError::Design(format!(
                "sample rate must be > 0, got {sample_rate_hz} Hz"
            )));
        }
        if !(cutoff_hz > 0.0 && cutoff_hz < 0.5 * sample_rate_hz) {
            return Err(FilterError::Design(format!(
                "cutoff must be between 0 and the Nyquist frequency {} Hz, got {cutoff_hz} Hz",
                0.5 * sample_rate_hz
            )));
        }
        let design = butter_dyn(
            order,
            vec![cutoff_hz],
            Some(FilterBandType::Lowpass),
            Some(false),
            Some(FilterOutputType::Sos),
            Some(sample_rate_hz),
        );
        let DigitalFilter::Sos(sos) = design else {
            return Err(FilterError::Design(
                "sci-rs did not return second-order sections".into(),
            ));
        };
        Ok(Self {
            order,
            cutoff_hz,
            sample_rate_hz,
            sos: sos.sos,
        })
    }

    /// scipy's default `padlen` for this filter: the series must be longer.
    pub fn pad_len(&self) -> usize {
        let bz = self.sos.iter().filter(|s| s.b[2] == 0.0).count();
        let az = self.sos.iter().filter(|s| s.a[2] == 0.0).count();
        3 * (2 * self.sos.len() + 1 - bz.min(az))
    }

    /// Forward-backward filtering of a gap-free series (`scipy.signal.sosfiltfilt`).
    pub fn filtfilt(&self, x: &[f64]) -> Result<Vec<f64>, FilterError> {
        if x.len() <= self.pad_len() {
            return Err(FilterError::TooShort {
                len: x.len(),
                pad: self.pad_len(),
            });
        }
        Ok(sosfiltfilt_dyn(x.iter(), &self.sos))
    }

    /// Filters each run of consecutive `Some` samples on its own; runs too
    /// short for the padding (and gaps) stay `None` and unflagged. A single
    /// NaN would spread over a whole run, so non-finite values count as gaps.
    pub fn filter_gappy(&self, x: &[Option<f64>]) -> GappyOutput {
        let mut values = vec![None; x.len()];
        let mut filtered = vec![false; x.len()];
        let mut k = 0;
        while k < x.len() {
            if !x[k].is_some_and(f64::is_finite) {
                k += 1;
                continue;
            }
            let start = k;
            while k < x.len() && x[k].is_some_and(f64::is_finite) {
                k += 1;
            }
            let run: Vec<f64> = x[start..k].iter().map(|v| v.unwrap_or(f64::NAN)).collect();
            if let Ok(y) = self.filtfilt(&run) {
                for (i, v) in y.into_iter().enumerate() {
                    values[start + i] = Some(v);
                    filtered[start + i] = true;
                }
            }
        }
        GappyOutput { values, filtered }
    }
}
