//! Restarted GMRES with right preconditioning, for the non-symmetric LSTDQ system.
//!
//! Right preconditioning (solve A P⁻¹ y = b, x = P⁻¹ y) keeps the residual that the Arnoldi
//! recurrence tracks equal to the true residual ‖b − A x‖, so the tolerance means what it
//! says; each restart recomputes the true residual explicitly. Every reduction runs in a fixed
//! order, so the result is a function of the inputs only (the operator must be deterministic
//! too).

/// Outcome of [`gmres`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct GmresStats {
    /// Matrix–vector products (Arnoldi steps) taken.
    pub iterations: usize,
    /// ‖b − A x‖₂ / ‖b‖₂ at the end (recomputed explicitly).
    pub residual: f64,
    /// Whether `residual ≤ tol`.
    pub converged: bool,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Four lanes in a fixed order: deterministic and vectorisable.
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// Solves A x = b by GMRES(`restart`) from the initial guess in `x`, with the preconditioner
/// `precond(r, z)`: z ≈ A⁻¹ r. `apply(v, y)` writes y = A v. Stops when
/// ‖b − A x‖ ≤ `tol` · ‖b‖ or after `max_iterations` products. A breakdown (a Krylov space
/// that stops growing) ends the cycle early with the exact solution on that space.
pub(super) fn gmres(
    apply: &mut dyn FnMut(&[f64], &mut [f64]),
    precond: &dyn Fn(&[f64], &mut [f64]),
    b: &[f64],
    x: &mut [f64],
    tol: f64,
    restart: usize,
    max_iterations: usize,
) -> GmresStats {
    let k = b.len();
    let m = restart.max(1);
    let bnorm = norm(b);
    let mut r = vec![0.0; k];
    let mut w = vec![0.0; k];
    let mut z = vec![0.0; k];
    let true_residual = |apply: &mut dyn FnMut(&[f64], &mut [f64]), x: &[f64], r: &mut [f64]| {
        let mut ax = vec![0.0; x.len()];
        apply(x, &mut ax);
        for i in 0..x.len() {
            r[i] = b[i] - ax[i];
        }
        norm(r)
    };
    if bnorm == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return GmresStats {
            iterations: 0,
            residual: 0.0,
            converged: true,
        };
    }
    let mut iterations = 0;
    let mut beta = true_residual(apply, x, &mut r);
    // Krylov basis V (m + 1 vectors) and the preconditioned directions Z = P⁻¹ V.
    let mut v: Vec<Vec<f64>> = Vec::with_capacity(m + 1);
    let mut zs: Vec<Vec<f64>> = Vec::with_capacity(m);
    let mut h = vec![0.0; (m + 1) * m];
    let (mut cs, mut sn, mut g) = (vec![0.0; m], vec![0.0; m], vec![0.0; m + 1]);
    while beta > tol * bnorm && iterations < max_iterations && beta.is_finite() {
        v.clear();
        zs.clear();
        v.push(r.iter().map(|ri| ri / beta).collect());
        h.iter_mut().for_each(|e| *e = 0.0);
        g.iter_mut().for_each(|e| *e = 0.0);
        g[0] = beta;
        let mut j = 0;
        while j < m && iterations < max_iterations {
            precond(&v[j], &mut z);
            apply(&z, &mut w);
            zs.push(z.clone());
            iterations += 1;
            // Modified Gram–Schmidt.
            for i in 0..=j {
                let hij = dot(&w, &v[i]);
                h[i * m + j] = hij;
                for (wl, vl) in w.iter_mut().zip(&v[i]) {
                    *wl -= hij * vl;
                }
            }
            let hn = norm(&w);
            h[(j + 1) * m + j] = hn;
            // Apply the previous Givens rotations, then a new one zeroing h[j+1, j].
            for i in 0..j {
                let (a, c) = (h[i * m + j], h[(i + 1) * m + j]);
                h[i * m + j] = cs[i] * a + sn[i] * c;
                h[(i + 1) * m + j] = -sn[i] * a + cs[i] * c;
            }
            let (a, c) = (h[j * m + j], h[(j + 1) * m + j]);
            let d = a.hypot(c);
            let (cj, sj) = if d == 0.0 { (1.0, 0.0) } else { (a / d, c / d) };
            cs[j] = cj;
            sn[j] = sj;
            h[j * m + j] = d;
            h[(j + 1) * m + j] = 0.0;
            g[j + 1] = -sj * g[j];
            g[j] *= cj;
            j += 1;
            let breakdown = hn <= f64::EPSILON * bnorm;
            if g[j].abs() <= tol * bnorm || breakdown {
                break;
            }
            v.push(w.iter().map(|wl| wl / hn).collect());
        }
        // Back-substitute the j × j triangle and update x += Z y.
        let mut y = vec![0.0; j];
        for i in (0..j).rev() {
            let mut s = g[i];
            for l in i + 1..j {
                s -= h[i * m + l] * y[l];
            }
            let d = h[i * m + i];
            y[i] = if d != 0.0 { s / d } else { 0.0 };
        }
        for (yi, zi) in y.iter().zip(&zs) {
            for (xl, zl) in x.iter_mut().zip(zi) {
                *xl += yi * zl;
            }
        }
        let before = beta;
        beta = true_residual(apply, x, &mut r);
        // A cycle that made no progress will not make any on a restart either.
        if beta.partial_cmp(&before) != Some(std::cmp::Ordering::Less) {
            break;
        }
    }
    let residual = beta / bnorm;
    GmresStats {
        iterations,
        residual,
        converged: residual <= tol,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_nonsymmetric_system_with_restarts() {
        // A = tridiagonal(−1, 4, −2) plus a far corner, b = A · (1, 2, ..., k).
        let k = 60;
        let mat = |v: &[f64], y: &mut [f64]| {
            for i in 0..k {
                let mut s = 4.0 * v[i];
                if i > 0 {
                    s -= v[i - 1];
                }
                if i + 1 < k {
                    s -= 2.0 * v[i + 1];
                }
                if i == 0 {
                    s += 0.5 * v[k - 1];
                }
                y[i] = s;
            }
        };
        let truth: Vec<f64> = (1..=k).map(|i| i as f64).collect();
        let mut b = vec![0.0; k];
        mat(&truth, &mut b);
        let mut x = vec![0.0; k];
        let mut apply = |v: &[f64], y: &mut [f64]| mat(v, y);
        let jacobi = |r: &[f64], z: &mut [f64]| z.iter_mut().zip(r).for_each(|(z, r)| *z = r / 4.0);
        let st = gmres(&mut apply, &jacobi, &b, &mut x, 1e-12, 10, 1000);
        assert!(st.converged, "{st:?}");
        assert!(st.iterations > 10, "needed a restart: {st:?}");
        for (a, t) in x.iter().zip(&truth) {
            assert!((a - t).abs() < 1e-9 * k as f64, "{a} vs {t}");
        }
        // Too few iterations: reported, not hidden.
        let mut x = vec![0.0; k];
        let st = gmres(&mut apply, &jacobi, &b, &mut x, 1e-12, 10, 3);
        assert!(!st.converged && st.iterations == 3 && st.residual > 1e-12);
    }
}
