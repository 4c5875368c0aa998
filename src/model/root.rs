//! A certified bracketing root finder. It keeps an interval `[lo, hi]` on which the function is
//! *certainly* negative at `lo` and *certainly* positive at `hi` — "certainly" meaning the value
//! exceeds its own evaluation error bound — so the returned interval provably contains a root
//! whatever the evaluation error. Library root finders return a point; the rungs need the
//! interval, because its width is their error bound.

use super::ModelError;

/// An interval that contains a root, and how it was found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bracket {
    pub lo: f64,
    pub hi: f64,
    pub iterations: usize,
}

impl Bracket {
    pub fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
    pub fn half_width(&self) -> f64 {
        0.5 * (self.hi - self.lo)
    }
}

/// The sign of `value` if `|value| > error`, else `None`.
fn certain_sign(value: f64, error: f64) -> Option<bool> {
    if value > error {
        Some(true)
    } else if value < -error {
        Some(false)
    } else {
        None
    }
}

/// Bisection on `f`, which returns `(value, error_bound)`. Requires `f(lo) < 0 < f(hi)` with
/// certainty. Stops when the interval is below `rel_tol × |hi| + abs_tol`, or when the midpoint's
/// sign cannot be told apart from its evaluation error (the root is then as well located as
/// the evaluation allows).
pub fn bisect(
    rung: &'static str,
    mut f: impl FnMut(f64) -> Result<(f64, f64), ModelError>,
    lo: f64,
    hi: f64,
    rel_tol: f64,
    abs_tol: f64,
) -> Result<Bracket, ModelError> {
    let (flo, elo) = f(lo)?;
    let (fhi, ehi) = f(hi)?;
    if certain_sign(flo, elo) != Some(false) || certain_sign(fhi, ehi) != Some(true) {
        return Err(ModelError::NotApplicable {
            rung,
            reason: format!(
                "root not bracketed: f({lo:.6e}) = {flo:.3e} ± {elo:.1e}, \
                 f({hi:.6e}) = {fhi:.3e} ± {ehi:.1e}"
            ),
        });
    }
    bisect_bracketed(f, lo, hi, rel_tol, abs_tol)
}

/// As [`bisect`], for an interval whose endpoints are known (by analysis, not evaluation) to
/// enclose the first sign change from negative to positive; the endpoints are not evaluated.
pub fn bisect_bracketed(
    mut f: impl FnMut(f64) -> Result<(f64, f64), ModelError>,
    mut lo: f64,
    mut hi: f64,
    rel_tol: f64,
    abs_tol: f64,
) -> Result<Bracket, ModelError> {
    let mut iterations = 0;
    while hi - lo > rel_tol * hi.abs().max(lo.abs()) + abs_tol && iterations < 400 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        iterations += 1;
        let (fm, em) = f(mid)?;
        match certain_sign(fm, em) {
            Some(false) => lo = mid,
            Some(true) => hi = mid,
            None => break,
        }
    }
    Ok(Bracket { lo, hi, iterations })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_sqrt2_to_tolerance() {
        let b = bisect("test", |x| Ok((x * x - 2.0, 0.0)), 0.0, 2.0, 1e-14, 0.0).unwrap();
        assert!(b.lo <= 2f64.sqrt() && 2f64.sqrt() <= b.hi);
        assert!(b.hi - b.lo < 1e-13);
    }

    #[test]
    fn stops_where_the_sign_is_uncertain() {
        // With an evaluation error of 1e-6, the root cannot be pinned closer than ~1e-6.
        let b = bisect("test", |x| Ok((x - 1.0, 1e-6)), 0.0, 3.0, 1e-15, 0.0).unwrap();
        assert!(b.lo <= 1.0 && 1.0 <= b.hi);
        assert!(b.hi - b.lo < 1e-5);
    }

    #[test]
    fn unbracketed_is_an_error() {
        assert!(bisect("test", |x| Ok((x * x + 1.0, 0.0)), -1.0, 1.0, 1e-12, 0.0).is_err());
    }
}
