//! A causal, low-lag estimate for the live display only (never logged as the
//! measurement): a constant-velocity Kalman filter on one angle.

/// Constant-velocity Kalman filter: state `[angle, rate]`, white-acceleration
/// process noise of spectral density `q` [rad^2/s^3], measurement noise `r` [rad^2].
#[derive(Debug, Clone, PartialEq)]
pub struct LiveEstimator {
    q: f64,
    r: f64,
    x: [f64; 2],
    p: [[f64; 2]; 2],
    t_s: Option<f64>,
}

impl LiveEstimator {
    /// A filter with process noise `q` and measurement noise `r` (see the type).
    pub fn new(q: f64, r: f64) -> Self {
        Self {
            q,
            r,
            x: [0.0; 2],
            p: [[1e6, 0.0], [0.0, 1e6]],
            t_s: None,
        }
    }

    /// Advances to `t_s` and takes the measurement if there is one (`None`:
    /// the marker was lost; the estimate is only predicted). Returns the angle estimate.
    pub fn update(&mut self, t_s: f64, z: Option<f64>) -> Option<f64> {
        let Some(t0) = self.t_s else {
            let z = z?;
            self.x = [z, 0.0];
            self.p = [[self.r, 0.0], [0.0, 1e2]];
            self.t_s = Some(t_s);
            return Some(z);
        };
        let dt = (t_s - t0).max(0.0);
        self.t_s = Some(t_s);
        // Predict.
        let x = [self.x[0] + dt * self.x[1], self.x[1]];
        let p = &self.p;
        let p00 = p[0][0] + dt * (p[1][0] + p[0][1]) + dt * dt * p[1][1] + self.q * dt.powi(3) / 3.0;
        let p01 = p[0][1] + dt * p[1][1] + self.q * dt * dt / 2.0;
        let p11 = p[1][1] + self.q * dt;
        self.x = x;
        self.p = [[p00, p01], [p01, p11]];
        if let Some(z) = z.filter(|z| z.is_finite()) {
            let s = p00 + self.r;
            let (k0, k1) = (p00 / s, p01 / s);
            let innovation = z - x[0];
            self.x = [x[0] + k0 * innovation, x[1] + k1 * innovation];
            self.p = [[(1.0 - k0) * p00, (1.0 - k0) * p01], [(1.0 - k0) * p01, p11 - k1 * p01]];
        }
        Some(self.x[0])
    }

    /// The current rate estimate [rad/s].
    pub fn rate(&self) -> f64 {
        self.x[1]
    }
}
