//! The Lyapunov equation T X + X Tᵀ + b bᵀ = 0 on a real Schur form, for the
//! CPU reference backend's rms columns.
//!
//! This file exists because the Kronecker form of the Lyapunov equation is an
//! n(n+1)/2-unknown dense solve (O(n⁶)), while on the quasi-triangular T that
//! the eigenvalue path already computed the same equation is a block back
//! substitution (Bartels & Stewart, CACM 15, 1972; the method of SLICOT
//! `SB03MD`, behind MATLAB's `lyap`): O(n³), one 1 × 1 … 4 × 4 system per
//! block pair. With blocks I, J of T (1 × 1 or 2 × 2), processed from the
//! bottom right,
//!
//! ```text
//!   T_II X_IJ + X_IJ T_JJᵀ = −b_I b_Jᵀ − Σ_{P>I} T_IP X_PJ − Σ_{Q>J} X_IQ T_JQᵀ,   J ≤ I,
//! ```
//!
//! and X_JI = X_IJᵀ. Each small equation is solved in its Kronecker form
//! (I ⊗ T_II + T_JJ ⊗ I) vec X_IJ = vec R by elimination with partial
//! pivoting; it is non-singular when no λ_i + λ_j vanishes, as for a stable T.

/// X with T X + X Tᵀ + b bᵀ = 0 for quasi-triangular T (no two consecutive
/// non-zero subdiagonal entries). `None` if a block system is singular or a
/// value is not finite.
pub fn lyapunov_quasi_triangular<const S: usize>(
    t: &[[f64; S]; S],
    b: &[f64; S],
) -> Option<[[f64; S]; S]> {
    // Block starts and sizes.
    let mut blocks = [(0usize, 0usize); S];
    let mut nb = 0;
    let mut k = 0;
    while k < S {
        let size = if k + 1 < S && t[k + 1][k] != 0.0 {
            2
        } else {
            1
        };
        blocks[nb] = (k, size);
        nb += 1;
        k += size;
    }
    let mut x = [[0.0f64; S]; S];
    for bi in (0..nb).rev() {
        let (i0, p) = blocks[bi];
        let i_end = i0 + p;
        for bj in (0..=bi).rev() {
            let (j0, q) = blocks[bj];
            let j_end = j0 + q;
            // R = −b_I b_Jᵀ − Σ_{P>I} T_IP X_PJ − Σ_{Q>J} X_IQ T_JQᵀ.
            let mut r = [[0.0f64; 2]; 2];
            for (a, row) in r.iter_mut().enumerate().take(p) {
                let ri = i0 + a;
                for (c, slot) in row.iter_mut().enumerate().take(q) {
                    let cj = j0 + c;
                    let mut v = -b[ri] * b[cj];
                    for pp in i_end..S {
                        v -= t[ri][pp] * x[pp][cj];
                    }
                    for qq in j_end..S {
                        v -= x[ri][qq] * t[cj][qq];
                    }
                    *slot = v;
                }
            }
            // (I_q ⊗ T_II + T_JJ ⊗ I_p) vec X = vec R, vec index c·p + a.
            let dim = p * q;
            let mut m = [[0.0f64; 4]; 4];
            let mut rhs = [0.0f64; 4];
            for c in 0..q {
                for a in 0..p {
                    let row = c * p + a;
                    rhs[row] = r[a][c];
                    for c2 in 0..q {
                        for a2 in 0..p {
                            let col = c2 * p + a2;
                            let mut v = 0.0;
                            if c == c2 {
                                v += t[i0 + a][i0 + a2];
                            }
                            if a == a2 {
                                v += t[j0 + c][j0 + c2];
                            }
                            m[row][col] = v;
                        }
                    }
                }
            }
            let mut sol = solve_small(&mut m, &mut rhs, dim)?;
            if bi == bj && p == 2 {
                // A diagonal 2 × 2 block: keep the symmetric part. For a lightly
                // damped pair the operator maps antisymmetric K to ≈ 2σK, so
                // the solve's rounding error is ~1/σ larger in that direction,
                // and the exact X_II is symmetric.
                let off = 0.5 * (sol[1] + sol[2]);
                (sol[1], sol[2]) = (off, off);
            }
            for c in 0..q {
                for a in 0..p {
                    let v = sol[c * p + a];
                    x[i0 + a][j0 + c] = v;
                    x[j0 + c][i0 + a] = v;
                }
            }
        }
    }
    x.iter().flatten().all(|v| v.is_finite()).then_some(x)
}

/// Gaussian elimination with partial pivoting on the leading `n` × `n` of `m`.
fn solve_small(m: &mut [[f64; 4]; 4], rhs: &mut [f64; 4], n: usize) -> Option<[f64; 4]> {
    for k in 0..n {
        let piv = (k..n).max_by(|&a, &b| m[a][k].abs().total_cmp(&m[b][k].abs()))?;
        if m[piv][k] == 0.0 {
            return None;
        }
        m.swap(k, piv);
        rhs.swap(k, piv);
        for i in k + 1..n {
            let f = m[i][k] / m[k][k];
            let (top, bottom) = m.split_at_mut(i);
            for (a, b) in bottom[0][k..n].iter_mut().zip(&top[k][k..n]) {
                *a -= f * b;
            }
            rhs[i] -= f * rhs[k];
        }
    }
    let mut x = [0.0f64; 4];
    for k in (0..n).rev() {
        let mut v = rhs[k];
        for j in k + 1..n {
            v -= m[k][j] * x[j];
        }
        x[k] = v / m[k][k];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Residual of the Lyapunov equation relative to its size, on seeded
    /// random stable quasi-triangular T with complex pairs and real
    /// eigenvalues, some lightly damped and some with close eigenvalues.
    #[test]
    #[allow(clippy::needless_range_loop)] // matrix code reads best with indices
    fn residual_is_at_rounding_level() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            const S: usize = 7;
            let mut t = [[0.0f64; S]; S];
            let mut k = 0;
            while k < S {
                let sigma = -10f64.powf(rng.random_range(-5.0..1.0));
                if k + 1 < S && rng.random_bool(0.6) {
                    let w = 10f64.powf(rng.random_range(-1.0..1.0));
                    let g = rng.random_range(0.2..5.0);
                    // [[σ, w g], [−w/g, σ]]: eigenvalues σ ± j w.
                    t[k][k] = sigma;
                    t[k + 1][k + 1] = sigma;
                    t[k][k + 1] = w * g;
                    t[k + 1][k] = -w / g;
                    k += 2;
                } else {
                    t[k][k] = sigma;
                    k += 1;
                }
            }
            for i in 0..S {
                for j in i + 1..S {
                    if !(j == i + 1 && t[j][i] != 0.0) {
                        t[i][j] = rng.random_range(-3.0..3.0);
                    }
                }
            }
            let b: [f64; S] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let x = lyapunov_quasi_triangular(&t, &b).expect("stable T");
            // ‖T X + X Tᵀ + b bᵀ‖_F against 2‖T‖_F‖X‖_F + ‖b‖²: the normwise
            // backward error the method guarantees (a wrong block is O(1)).
            let fro = |m: &[[f64; S]; S]| m.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
            let mut r = [[0.0f64; S]; S];
            for i in 0..S {
                for j in 0..S {
                    r[i][j] = b[i] * b[j];
                    for k in 0..S {
                        r[i][j] += t[i][k] * x[k][j] + x[i][k] * t[j][k];
                    }
                }
            }
            let bb: f64 = b.iter().map(|v| v * v).sum();
            let worst = fro(&r) / (2.0 * fro(&t) * fro(&x) + bb);
            // 4e-17 at worst here; without the symmetric projection of the
            // diagonal 2 × 2 blocks it was 1.4e-12.
            assert!(worst < 1e-15, "case {case}: relative residual {worst:e}");
            assert!((0..S).all(|i| x[i][i] >= 0.0), "case {case}: X not PSD");
        }
    }
}
