//! Real-valued features of continuous observations: radial basis functions on a grid,
//! polynomials, or a closure, read by [`Basis::add_real`](super::Basis::add_real) blocks.
//!
//! A state shows the Q-function its values through [`QState`]: the discrete values that
//! indicator, tables and custom blocks read, and a real-valued observation that real blocks
//! read. A real block over agent scope A with a family g of m functions of a few observation
//! entries (its *inputs*) has the m · |A| features φ_{(a', k)}(x, a) = g_k(x) · 1[a_A = a']:
//! a separate linear function of the observation for every joint action of its agents
//! (feature index a' · m + k, a' the index of the scope's joint action, agents sorted, last
//! fastest). Conditioning on x evaluates g once and writes |A| dot products of length m.

use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Most functions in one real feature family.
pub const MAX_REAL_FEATURES: usize = 1 << 16;

/// Most observation entries one family reads.
pub const MAX_REAL_INPUTS: usize = 16;

/// What a Q-function reads of a state: its discrete values (for indicator, tables and custom
/// blocks, one per state variable of the basis) and its real-valued observation (for real
/// blocks, [`super::Basis::real_inputs`] entries).
///
/// Implemented for `[usize]`, `Vec<usize>` and `[usize; N]` (discrete states), `[f64]` and
/// `Vec<f64>` (continuous ones), [`StateParts`] (both), references to any of them, and
/// [`super::TiledState`] (its tiles and the observation they came from, so tile and real
/// blocks can share a basis); a state type of your own implements one or both methods:
/// ```
/// use coordinated_rl::basis::QState;
/// struct Robot { cell: Vec<usize>, pose: Vec<f64> }
/// impl QState for Robot {
///     fn discrete(&self) -> &[usize] { &self.cell }
///     fn real(&self) -> &[f64] { &self.pose }
/// }
/// ```
pub trait QState {
    /// The discrete values (empty by default).
    fn discrete(&self) -> &[usize] {
        &[]
    }

    /// The real-valued observation (empty by default).
    fn real(&self) -> &[f64] {
        &[]
    }
}

impl QState for [usize] {
    fn discrete(&self) -> &[usize] {
        self
    }
}

impl QState for Vec<usize> {
    fn discrete(&self) -> &[usize] {
        self
    }
}

impl<const N: usize> QState for [usize; N] {
    fn discrete(&self) -> &[usize] {
        self
    }
}

impl QState for [f64] {
    fn real(&self) -> &[f64] {
        self
    }
}

impl QState for Vec<f64> {
    fn real(&self) -> &[f64] {
        self
    }
}

impl<S: QState + ?Sized> QState for &S {
    fn discrete(&self) -> &[usize] {
        (**self).discrete()
    }
    fn real(&self) -> &[f64] {
        (**self).real()
    }
}

/// An owned state with both parts: what learners store of a simulator's state when they keep
/// samples (the values a Q-function reads, not the simulator's own type).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateParts {
    /// The discrete values ([`QState::discrete`]).
    pub discrete: Vec<usize>,
    /// The real observation ([`QState::real`]).
    pub real: Vec<f64>,
}

impl StateParts {
    /// Copies both parts of `s`.
    pub fn of<S: QState + ?Sized>(s: &S) -> Self {
        StateParts {
            discrete: s.discrete().to_vec(),
            real: s.real().to_vec(),
        }
    }

    /// Copies both parts of `x` in, keeping the buffers.
    pub(crate) fn set(&mut self, x: Obs<'_>) {
        self.discrete.clear();
        self.discrete.extend_from_slice(x.d);
        self.real.clear();
        self.real.extend_from_slice(x.r);
    }
}

impl QState for StateParts {
    fn discrete(&self) -> &[usize] {
        &self.discrete
    }
    fn real(&self) -> &[f64] {
        &self.real
    }
}

/// A state's two parts, as the Q-function's internals pass them.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Obs<'a> {
    /// Discrete values.
    pub(crate) d: &'a [usize],
    /// Real-valued observation.
    pub(crate) r: &'a [f64],
}

impl<'a> Obs<'a> {
    /// The parts of `s`.
    #[inline]
    pub(crate) fn of<S: QState + ?Sized>(s: &'a S) -> Self {
        Obs {
            d: s.discrete(),
            r: s.real(),
        }
    }

    /// A discrete state without an observation.
    #[cfg(test)]
    pub(crate) fn discrete(d: &'a [usize]) -> Self {
        Obs { d, r: &[] }
    }
}

/// The closure type behind [`RealFeatures`]: `f(inputs, out)` writes the family's functions of
/// the gathered inputs.
pub type RealFn = dyn Fn(&[f64], &mut [f64]) + Send + Sync;

/// A family of m real functions of a few observation entries (see the module docs).
#[derive(Clone)]
pub struct RealFeatures {
    inputs: usize,
    len: usize,
    describe: String,
    f: Arc<RealFn>,
    /// What [`RealFeatures::rbf`] or [`RealFeatures::polynomial`] built it from (`None` for a
    /// custom family): weight files record it, so the family is rebuilt on reading.
    spec: Option<RealSpec>,
}

/// The parameters of one of the crate's real feature families ([`RealFeatures::spec`]), from
/// which [`RealFeatures::from_spec`] rebuilds the same functions; part of the Q-function file
/// format.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum RealSpec {
    /// [`RealFeatures::rbf`] of this grid.
    Rbf(RbfGrid),
    /// [`RealFeatures::polynomial`] of this degree and box.
    Polynomial {
        /// Largest total degree.
        degree: usize,
        /// Lower corner of the box.
        low: Vec<f64>,
        /// Upper corner of the box.
        high: Vec<f64>,
    },
}

impl fmt::Debug for RealFeatures {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "RealFeatures({})", self.describe)
    }
}

/// A grid of Gaussian radial basis functions over a box of the inputs
/// ([`RealFeatures::rbf`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RbfGrid {
    /// Lower corner of the box, one entry per input.
    pub low: Vec<f64>,
    /// Upper corner (each above `low`).
    pub high: Vec<f64>,
    /// Centres per input (at least 1): evenly spaced from `low` to `high` inclusive (one centre
    /// sits in the middle).
    pub centres: Vec<usize>,
    /// Width σ_d of every function along input d, in units of the grid spacing
    /// (high_d − low_d) / (centres_d − 1) (of high_d − low_d for one centre); 1 overlaps
    /// neighbouring functions at e^(−1/2) ≈ 0.61 of their peak.
    pub width: f64,
    /// Divide the functions by their sum (a partition of unity: every g_c(x) in [0, 1] and
    /// Σ_c g_c(x) = 1), computed stably for any x. Normalised functions make each block an
    /// *averager* of its weights, which online TD learning needs: with the unnormalised
    /// Gaussians a state between narrow centres has a small feature vector and its successor
    /// a large one, and coordinated Q-learning diverged on the reservoirs (width 0.3, 3 of 5
    /// seeds; `tests/real_features.rs`); normalised, it did not.
    pub normalized: bool,
}

impl Default for RbfGrid {
    /// One input on [0, 1] with 8 centres, width 0.5, normalised.
    fn default() -> Self {
        RbfGrid {
            low: vec![0.0],
            high: vec![1.0],
            centres: vec![8],
            width: 0.5,
            normalized: true,
        }
    }
}

/// Checks a box of `what` over `inputs` inputs.
fn check_box(what: &str, low: &[f64], high: &[f64]) -> Result<()> {
    if low.len() != high.len() {
        return Err(Error::ShapeMismatch {
            what: format!("{what}: corners of the box"),
            expected: low.len().to_string(),
            got: high.len().to_string(),
        });
    }
    if low.is_empty() || low.len() > MAX_REAL_INPUTS {
        return Err(Error::InvalidInput {
            what: what.into(),
            reason: format!(
                "reads {} inputs; 1 to {MAX_REAL_INPUTS} are allowed",
                low.len()
            ),
        });
    }
    for (d, (&l, &h)) in low.iter().zip(high).enumerate() {
        // The span must be a normal float too: a scale of 1 / (h − l) must stay finite.
        if !(l.is_finite() && h.is_finite() && h > l && (h - l).is_normal()) {
            return Err(Error::InvalidInput {
                what: what.into(),
                reason: format!("input {d}: the range [{l}, {h}] is not a finite, non-empty box"),
            });
        }
    }
    Ok(())
}

impl RealFeatures {
    /// Gaussian radial basis functions on a grid: one function per grid point c (inputs
    /// outermost first, the last fastest), g_c(x) = exp(−½ Σ_d ((x_d − c_d) / σ_d)²), divided
    /// by Σ_c g_c(x) when [`RbfGrid::normalized`].
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for an empty or oversized box, a bound that is not finite, a
    /// width that is not a positive normal float, zero centres, or more than
    /// [`MAX_REAL_FEATURES`] grid points; [`Error::ShapeMismatch`] for vectors of different
    /// lengths.
    pub fn rbf(grid: RbfGrid) -> Result<Self> {
        let what = "radial basis functions";
        let spec = RealSpec::Rbf(grid.clone());
        check_box(what, &grid.low, &grid.high)?;
        if grid.centres.len() != grid.low.len() {
            return Err(Error::ShapeMismatch {
                what: format!("{what}: centres per input"),
                expected: grid.low.len().to_string(),
                got: grid.centres.len().to_string(),
            });
        }
        if !(grid.width.is_normal() && grid.width > 0.0) {
            return Err(Error::InvalidInput {
                what: what.into(),
                reason: format!("width {} is not a positive normal float", grid.width),
            });
        }
        let mut len: usize = 1;
        for (d, &c) in grid.centres.iter().enumerate() {
            if c == 0 {
                return Err(Error::InvalidInput {
                    what: what.into(),
                    reason: format!("input {d} has no centre"),
                });
            }
            len = len
                .checked_mul(c)
                .filter(|&l| l <= MAX_REAL_FEATURES)
                .ok_or_else(|| Error::InvalidInput {
                    what: what.into(),
                    reason: format!("more than {MAX_REAL_FEATURES} grid points"),
                })?;
        }
        // Per input: the centres and 1 / σ (finite: refused below otherwise).
        let axes: Vec<(Vec<f64>, f64)> = grid
            .centres
            .iter()
            .zip(grid.low.iter().zip(&grid.high))
            .map(|(&c, (&l, &h))| {
                let spacing = if c > 1 {
                    (h - l) / (c - 1) as f64
                } else {
                    h - l
                };
                let centres = if c > 1 {
                    (0..c).map(|i| l + spacing * i as f64).collect()
                } else {
                    vec![0.5 * (l + h)]
                };
                (centres, 1.0 / (grid.width * spacing))
            })
            .collect();
        if let Some(d) = axes.iter().position(|(_, inv)| !inv.is_finite()) {
            return Err(Error::InvalidInput {
                what: what.into(),
                reason: format!(
                    "input {d}: width {} × spacing is too small for a finite scale",
                    grid.width
                ),
            });
        }
        let describe = format!(
            "rbf grid {:?} over [{:?}, {:?}], width {}{}",
            grid.centres,
            grid.low,
            grid.high,
            grid.width,
            if grid.normalized { ", normalised" } else { "" }
        );
        let inputs = axes.len();
        let normalized = grid.normalized;
        let f = move |x: &[f64], out: &mut [f64]| {
            // Σ_d of the squared scaled distances, accumulated input by input over the grid
            // (row-major, last input fastest): out first holds the exponent.
            out.fill(0.0);
            let mut block = out.len();
            for (d, (centres, inv)) in axes.iter().enumerate() {
                block /= centres.len();
                for (i, o) in out.iter_mut().enumerate() {
                    let c = centres[(i / block) % centres.len()];
                    // Clamped so that Σ_d z² stays finite for any finite input.
                    let z = ((x[d] - c) * inv).clamp(-1e150, 1e150);
                    *o += z * z;
                }
            }
            if normalized {
                // exp(−½ (d_c − min d)) / Σ: the nearest centre's term is 1, so the sum never
                // underflows, however far x lies from the grid.
                let least = out.iter().copied().fold(f64::INFINITY, f64::min);
                let mut sum = 0.0;
                for o in out.iter_mut() {
                    *o = (-0.5 * (*o - least)).exp();
                    sum += *o;
                }
                let inv = 1.0 / sum;
                out.iter_mut().for_each(|o| *o *= inv);
            } else {
                for o in out.iter_mut() {
                    *o = (-0.5 * *o).exp();
                }
            }
        };
        Ok(RealFeatures {
            inputs,
            len,
            describe,
            f: Arc::new(f),
            spec: Some(spec),
        })
    }

    /// Every monomial of total degree at most `degree` in the inputs scaled to [−1, 1] by the
    /// box (u_d = 2 (x_d − low_d) / (high_d − low_d) − 1), the constant 1 first, then by
    /// increasing degree, each degree in lexicographic order of the exponents (first input
    /// highest first): C(inputs + degree, degree) functions.
    ///
    /// # Errors
    /// As [`RealFeatures::rbf`] for the box; [`Error::InvalidInput`] for more than
    /// [`MAX_REAL_FEATURES`] monomials.
    pub fn polynomial(degree: usize, low: Vec<f64>, high: Vec<f64>) -> Result<Self> {
        let what = "polynomial features";
        let spec = RealSpec::Polynomial {
            degree,
            low: low.clone(),
            high: high.clone(),
        };
        check_box(what, &low, &high)?;
        let inputs = low.len();
        // Exponent vectors by degree, then lexicographically descending.
        let mut exps: Vec<Vec<u32>> = Vec::new();
        for total in 0..=degree {
            let before = exps.len();
            let mut e = vec![0u32; inputs];
            fill_degree(&mut e, 0, total as u32, &mut exps, MAX_REAL_FEATURES + 1);
            if exps.len() > MAX_REAL_FEATURES || (total > 0 && exps.len() == before) {
                break;
            }
        }
        if exps.len() > MAX_REAL_FEATURES {
            return Err(Error::InvalidInput {
                what: what.into(),
                reason: format!(
                    "degree {degree} in {inputs} inputs has more than {MAX_REAL_FEATURES} monomials"
                ),
            });
        }
        let scale: Vec<(f64, f64)> = low
            .iter()
            .zip(&high)
            .map(|(&l, &h)| (l, 2.0 / (h - l)))
            .collect();
        let len = exps.len();
        let describe = format!("polynomial of degree {degree} over [{low:?}, {high:?}]");
        let f = move |x: &[f64], out: &mut [f64]| {
            for (o, e) in out.iter_mut().zip(&exps) {
                let mut v = 1.0;
                for ((&xd, &(l, s)), &p) in x.iter().zip(&scale).zip(e) {
                    if p > 0 {
                        // p ≤ the degree, below 2^16 by the monomial cap.
                        v *= ((xd - l) * s - 1.0).powi(p as i32);
                    }
                }
                *o = v;
            }
        };
        Ok(RealFeatures {
            inputs,
            len,
            describe,
            f: Arc::new(f),
            spec: Some(spec),
        })
    }

    /// A family of `len` functions of `inputs` observation entries computed by a closure
    /// `f(inputs, out)`.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for no or more than [`MAX_REAL_INPUTS`] inputs, or no or more
    /// than [`MAX_REAL_FEATURES`] functions.
    pub fn custom(
        inputs: usize,
        len: usize,
        f: impl Fn(&[f64], &mut [f64]) + Send + Sync + 'static,
    ) -> Result<Self> {
        if !(1..=MAX_REAL_INPUTS).contains(&inputs) || !(1..=MAX_REAL_FEATURES).contains(&len) {
            return Err(Error::InvalidInput {
                what: "custom real features".into(),
                reason: format!(
                    "{inputs} inputs and {len} functions; 1 to {MAX_REAL_INPUTS} and 1 to \
                     {MAX_REAL_FEATURES} are allowed"
                ),
            });
        }
        Ok(RealFeatures {
            inputs,
            len,
            describe: format!("custom: {len} functions of {inputs} inputs"),
            f: Arc::new(f),
            spec: None,
        })
    }

    /// The parameters it was built from, for [`RealFeatures::rbf`] and
    /// [`RealFeatures::polynomial`] (`None` for [`RealFeatures::custom`]).
    pub fn spec(&self) -> Option<&RealSpec> {
        self.spec.as_ref()
    }

    /// The family of `spec`: [`RealFeatures::rbf`] or [`RealFeatures::polynomial`] of its
    /// parameters, the same functions as the family it was taken from.
    ///
    /// # Errors
    /// Those of the constructor.
    pub fn from_spec(spec: &RealSpec) -> Result<Self> {
        match spec {
            RealSpec::Rbf(grid) => RealFeatures::rbf(grid.clone()),
            RealSpec::Polynomial { degree, low, high } => {
                RealFeatures::polynomial(*degree, low.clone(), high.clone())
            }
        }
    }

    /// Observation entries read.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// Functions in the family (m).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the family is empty (never: every constructor refuses it).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// What the family is, for files and messages.
    pub fn describe(&self) -> &str {
        &self.describe
    }

    /// g(x) into `out`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for `x` not [`inputs`](Self::inputs) long or `out` not
    /// [`len`](Self::len) long.
    pub fn eval(&self, x: &[f64], out: &mut [f64]) -> Result<()> {
        if x.len() != self.inputs || out.len() != self.len {
            return Err(Error::ShapeMismatch {
                what: format!("inputs and outputs of {}", self.describe),
                expected: format!("{}, {}", self.inputs, self.len),
                got: format!("{}, {}", x.len(), out.len()),
            });
        }
        (self.f)(x, out);
        Ok(())
    }

    /// g(x) into `out` for lengths the caller guarantees.
    #[inline]
    pub(crate) fn eval_unchecked(&self, x: &[f64], out: &mut [f64]) {
        (self.f)(x, out);
    }
}

/// Appends every exponent vector of total `left` over `e[d..]` (lexicographically
/// descending), stopping once `out` holds `cap` vectors.
fn fill_degree(e: &mut [u32], d: usize, left: u32, out: &mut Vec<Vec<u32>>, cap: usize) {
    if out.len() >= cap {
        return;
    }
    if d + 1 == e.len() {
        e[d] = left;
        out.push(e.to_vec());
        e[d] = 0;
        return;
    }
    for p in (0..=left).rev() {
        e[d] = p;
        fill_degree(e, d + 1, left - p, out, cap);
    }
    e[d] = 0;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rbf_grid_matches_a_direct_evaluation() {
        let g = RealFeatures::rbf(RbfGrid {
            low: vec![0.0, -1.0],
            high: vec![1.0, 1.0],
            centres: vec![3, 2],
            width: 0.8,
            normalized: false,
        })
        .unwrap();
        assert_eq!((g.inputs(), g.len()), (2, 6));
        let x = [0.3, 0.25];
        let mut out = vec![0.0; 6];
        g.eval(&x, &mut out).unwrap();
        let (c0, c1) = ([0.0, 0.5, 1.0], [-1.0, 1.0]);
        let (s0, s1) = (0.8 * 0.5, 0.8 * 2.0);
        for i in 0..3 {
            for j in 0..2 {
                let z0 = (x[0] - c0[i]) / s0;
                let z1 = (x[1] - c1[j]) / s1;
                let want = (-0.5 * (z0 * z0 + z1 * z1)).exp();
                assert!((out[i * 2 + j] - want).abs() < 1e-15, "{i} {j}");
            }
        }
        // One centre sits in the middle of its range.
        let one = RealFeatures::rbf(RbfGrid {
            low: vec![2.0],
            high: vec![4.0],
            centres: vec![1],
            width: 1.0,
            normalized: false,
        })
        .unwrap();
        let mut o = [0.0];
        one.eval(&[3.0], &mut o).unwrap();
        assert_eq!(o[0], 1.0);
        // Normalised: the same functions divided by their sum, even far outside the box.
        let norm = RealFeatures::rbf(RbfGrid {
            low: vec![0.0, -1.0],
            high: vec![1.0, 1.0],
            centres: vec![3, 2],
            width: 0.8,
            normalized: true,
        })
        .unwrap();
        let mut n = vec![0.0; 6];
        norm.eval(&x, &mut n).unwrap();
        let sum: f64 = out.iter().sum();
        for (a, b) in n.iter().zip(&out) {
            assert!((a - b / sum).abs() < 1e-15);
        }
        for far in [[1e6, -1e6], [1e160, 0.0], [f64::MAX, -f64::MAX]] {
            norm.eval(&far, &mut n).unwrap();
            assert!(
                (n.iter().sum::<f64>() - 1.0).abs() < 1e-12,
                "{far:?}: {n:?}"
            );
            assert!(n.iter().all(|v| v.is_finite() && *v >= 0.0));
        }
        // A width too small for a finite scale is refused.
        assert!(
            RealFeatures::rbf(RbfGrid {
                width: f64::MIN_POSITIVE,
                ..RbfGrid::default()
            })
            .is_err()
        );
    }

    #[test]
    fn polynomial_monomials_in_order() {
        let p = RealFeatures::polynomial(2, vec![0.0, 0.0], vec![2.0, 4.0]).unwrap();
        assert_eq!(p.len(), 6);
        let mut out = vec![0.0; 6];
        p.eval(&[1.5, 1.0], &mut out).unwrap();
        let (u, v) = (0.5, -0.5);
        let want = [1.0, u, v, u * u, u * v, v * v];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-15, "{out:?}");
        }
        // C(3 + 3, 3) = 20 monomials of degree ≤ 3 in 3 inputs.
        let p3 = RealFeatures::polynomial(3, vec![0.0; 3], vec![1.0; 3]).unwrap();
        assert_eq!(p3.len(), 20);
    }

    #[test]
    fn bad_families_are_refused() {
        let rbf = |low: Vec<f64>, high: Vec<f64>, centres: Vec<usize>, width: f64| {
            RealFeatures::rbf(RbfGrid {
                low,
                high,
                centres,
                width,
                normalized: true,
            })
        };
        assert!(rbf(vec![], vec![], vec![], 1.0).is_err());
        assert!(rbf(vec![0.0], vec![0.0], vec![2], 1.0).is_err());
        assert!(rbf(vec![0.0], vec![f64::INFINITY], vec![2], 1.0).is_err());
        assert!(rbf(vec![0.0], vec![1.0], vec![0], 1.0).is_err());
        assert!(rbf(vec![0.0], vec![1.0], vec![2], 0.0).is_err());
        assert!(rbf(vec![0.0], vec![1.0], vec![2, 2], 1.0).is_err());
        assert!(rbf(vec![0.0; 2], vec![1.0; 2], vec![1 << 9, 1 << 9], 1.0).is_err());
        assert!(rbf(vec![0.0; 2], vec![1.0; 2], vec![usize::MAX, 2], 1.0).is_err());
        assert!(RealFeatures::polynomial(40, vec![0.0; 8], vec![1.0; 8]).is_err());
        assert!(RealFeatures::polynomial(usize::MAX, vec![0.0], vec![1.0]).is_err());
        assert!(RealFeatures::custom(0, 3, |_, _| {}).is_err());
        assert!(RealFeatures::custom(2, 0, |_, _| {}).is_err());
        let p = RealFeatures::polynomial(1, vec![0.0], vec![1.0]).unwrap();
        assert!(p.eval(&[0.0, 1.0], &mut [0.0; 2]).is_err());
    }
}
