//! One-dimensional search: the golden-section maximum that the sweep's peak
//! PSD search (CPU twin of `shaders/frequency_response.wgsl`'s) and the disk
//! margins' minimum over frequency both use.

/// (√5 − 1)/2, the golden-section ratio.
pub const GOLDEN: f64 = 0.618_033_988_749_894_9;

/// Golden-section search for the maximum of `g` on [a, b] in `iters` steps
/// (`iters + 2` evaluations): (argmax, max).
pub fn golden_max(mut a: f64, mut b: f64, iters: u32, mut g: impl FnMut(f64) -> f64) -> (f64, f64) {
    let mut x1 = b - GOLDEN * (b - a);
    let mut x2 = a + GOLDEN * (b - a);
    let mut g1 = g(x1);
    let mut g2 = g(x2);
    for _ in 0..iters {
        if g1 >= g2 {
            b = x2;
            x2 = x1;
            g2 = g1;
            x1 = b - GOLDEN * (b - a);
            g1 = g(x1);
        } else {
            a = x1;
            x1 = x2;
            g1 = g2;
            x2 = a + GOLDEN * (b - a);
            g2 = g(x2);
        }
    }
    if g1 >= g2 {
        (x1, g1)
    } else {
        (x2, g2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_section_finds_a_parabola_peak() {
        let (x, g) = golden_max(0.0, 1.0, 40, |x| 1.0 - (x - 0.3) * (x - 0.3));
        assert!((x - 0.3).abs() < 1e-7 && (g - 1.0).abs() < 1e-14);
    }
}
