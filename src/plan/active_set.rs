//! The dual active-set method of Goldfarb and Idnani (Math. Programming 27,
//! 1983) for the SQP's small dense strictly convex QPs:
//! `min 1/2 d^T H d + g^T d  s.t.  c + C d = 0,  m + G d >= 0`.
//!
//! Why not the interior point alone: a re-plan's QP has 21 variables and
//! about 150 bound rows, of which a handful are active. Clarabel factors its
//! whole KKT system a dozen times for it (a fifth of a campaign's time);
//! this method starts at the equality-constrained minimum and adds the most
//! violated bound, one at a time, each step a solve of the size of the
//! active set. It stays dual feasible throughout, so an unbounded dual step
//! says the QP is infeasible (a bound nearly dependent on the active ones,
//! to 1e-12, counts as dependent). The caller falls back to Clarabel if H is
//! not positive definite, the equalities are dependent or the iteration cap
//! is met.

use nalgebra::{DMatrix, DVector};

/// The QP, with the stationarity convention `H d + g + C^T lambda - G^T nu = 0`.
#[derive(Debug, Clone, Copy)]
pub struct Qp<'a> {
    /// Hessian H (n x n), positive definite.
    pub h: &'a DMatrix<f64>,
    /// Gradient g (n).
    pub g: &'a DVector<f64>,
    /// Equality Jacobian C (m x n) and values c: `c + C d = 0`.
    pub eq: (&'a DMatrix<f64>, &'a DVector<f64>),
    /// Bound Jacobian G (k x n) and margins m: `m + G d >= 0`.
    pub bounds: (&'a DMatrix<f64>, &'a DVector<f64>),
}

/// The step, the equality multipliers lambda and the bound multipliers nu >= 0.
pub type Solution = (DVector<f64>, DVector<f64>, DVector<f64>);

/// Why there is no solution from this method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// No step keeps every bound and equality.
    Infeasible,
    /// H is not positive definite, or the equalities are dependent.
    Singular,
    /// The iteration cap was met (degenerate cycling).
    Stalled,
}

/// Constraint k (equalities first, then bounds) as `a_k^T d (= or >=) b_k`.
struct Constraints<'a> {
    qp: Qp<'a>,
    hinv: DMatrix<f64>,
    m_eq: usize,
}

/// Solves `qp` (see the module doc).
pub fn solve(qp: Qp<'_>) -> Result<Solution, Failure> {
    let hinv = nalgebra::Cholesky::new(qp.h.clone())
        .ok_or(Failure::Singular)?
        .inverse();
    let cons = Constraints {
        qp,
        hinv,
        m_eq: qp.eq.0.nrows(),
    };
    let k = qp.bounds.0.nrows();
    let mut active: Vec<usize> = (0..cons.m_eq).collect();
    let (mut d, mut u) = cons.solve_active(&active)?;
    for _ in 0..4 * (k + 5) {
        let Some(p) = cons.most_violated(&d, &active) else {
            return Ok(cons.multipliers(d, &active, &u));
        };
        cons.add(p, &mut active, &mut d, &mut u)?;
        (d, u) = cons.solve_active(&active)?;
    }
    Err(Failure::Stalled)
}

impl Constraints<'_> {
    fn normal(&self, k: usize) -> DVector<f64> {
        if k < self.m_eq {
            self.qp.eq.0.row(k).transpose()
        } else {
            self.qp.bounds.0.row(k - self.m_eq).transpose()
        }
    }

    fn rhs(&self, k: usize) -> f64 {
        if k < self.m_eq {
            -self.qp.eq.1[k]
        } else {
            -self.qp.bounds.1[k - self.m_eq]
        }
    }

    /// `W = H^-1 N` and `S = N^T H^-1 N` of the active normals N.
    fn schur(&self, active: &[usize]) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut n = DMatrix::zeros(self.qp.g.len(), active.len());
        for (j, &k) in active.iter().enumerate() {
            n.set_column(j, &self.normal(k));
        }
        let w = &self.hinv * &n;
        let s = n.transpose() * &w;
        (w, s)
    }

    /// The minimum with the active constraints as equalities, and their
    /// multipliers u: `H d + g = N u`.
    fn solve_active(&self, active: &[usize]) -> Result<(DVector<f64>, DVector<f64>), Failure> {
        let (w, s) = self.schur(active);
        let hinv_g = &self.hinv * self.qp.g;
        let b = DVector::from_iterator(active.len(), active.iter().map(|&k| self.rhs(k))) + w.transpose() * self.qp.g;
        let u = if active.is_empty() {
            DVector::zeros(0)
        } else {
            s.lu().solve(&b).ok_or(Failure::Singular)?
        };
        Ok((&w * &u - hinv_g, u))
    }

    /// The bound violated most (by its distance in d), beyond rounding.
    fn most_violated(&self, d: &DVector<f64>, active: &[usize]) -> Option<usize> {
        let (g, m) = self.qp.bounds;
        let values = m + g * d;
        let d_norm = d.norm();
        let mut worst = None;
        let mut worst_distance = 0.0;
        for (i, &v) in values.iter().enumerate() {
            let k = self.m_eq + i;
            let a_norm = g.row(i).norm();
            if active.contains(&k) || v >= -1e-11 * (1.0_f64).max(m[i].abs()).max(a_norm * d_norm) {
                continue;
            }
            let distance = v / a_norm.max(f64::MIN_POSITIVE);
            if distance < worst_distance {
                (worst, worst_distance) = (Some(k), distance);
            }
        }
        worst
    }

    /// Makes bound p hold, dropping active bounds whose multiplier would turn
    /// negative on the way (the dual step); `d` and `u` move along.
    fn add(
        &self,
        p: usize,
        active: &mut Vec<usize>,
        d: &mut DVector<f64>,
        u: &mut DVector<f64>,
    ) -> Result<(), Failure> {
        let a_p = self.normal(p);
        let hinv_a = &self.hinv * &a_p;
        let mut u_p = 0.0;
        for _ in 0..=active.len() {
            let (w, s) = self.schur(active);
            let r = if active.is_empty() {
                DVector::zeros(0)
            } else {
                s.lu().solve(&(w.transpose() * &a_p)).ok_or(Failure::Singular)?
            };
            let z = &hinv_a - &w * &r;
            // Blocking: the active bound whose multiplier reaches zero first
            // (a multiplier re-solved to -1e-17 counts as zero, not as a step back).
            let block = (self.m_eq..active.len())
                .filter(|&j| r[j] > 0.0)
                .map(|j| (u[j].max(0.0) / r[j], j))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let zn = z.dot(&a_p);
            let full = if zn > 1e-12 * a_p.dot(&hinv_a) {
                Some(-(a_p.dot(d) - self.rhs(p)) / zn)
            } else {
                None
            };
            let t = match (full, block) {
                (None, None) => return Err(Failure::Infeasible),
                (Some(t2), Some((t1, _))) if t1 < t2 => t1,
                (Some(t2), _) => {
                    *d += &z * t2;
                    *u -= &r * t2;
                    active.push(p);
                    *u = u.push(u_p + t2);
                    return Ok(());
                }
                (None, Some((t1, _))) => t1,
            };
            let j = block.expect("a partial step has a blocking bound").1;
            *d += &z * t;
            *u -= &r * t;
            u_p += t;
            active.remove(j);
            *u = u.clone().remove_row(j);
        }
        Err(Failure::Stalled)
    }

    /// `(d, lambda, nu)` in the module's convention from the active set's u.
    fn multipliers(&self, d: DVector<f64>, active: &[usize], u: &DVector<f64>) -> Solution {
        let lambda = DVector::from_iterator(self.m_eq, (0..self.m_eq).map(|j| -u[j]));
        let mut nu = DVector::zeros(self.qp.bounds.0.nrows());
        for (j, &k) in active.iter().enumerate().skip(self.m_eq) {
            nu[k - self.m_eq] = u[j].max(0.0);
        }
        (d, lambda, nu)
    }
}

#[cfg(test)]
mod tests;
