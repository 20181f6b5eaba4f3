//! Root loci: eigenvalues across a parameter sweep, matched into traces so that
//! one trace follows one eigenvalue (as in the paper's Figs. 6 and 7).

use nalgebra::Complex;
use rig_analysis::linear;
use rig_config::{ConfigError, ConfigSource, Override, ReferenceMode};
use rig_model::linear::LinearParams;

/// A sweep's result: `values[s]` is the parameter at step s and
/// `traces[t][s]` the eigenvalue that trace t follows at that step.
#[derive(Debug, Clone)]
pub struct Locus {
    pub param: String,
    pub mode: ReferenceMode,
    pub values: Vec<f64>,
    pub traces: Vec<Vec<Complex<f64>>>,
}

impl Locus {
    /// Steps at which some eigenvalue has a non-negative real part.
    /// Zero eigenvalues of the position-mode integrator pair (Table 1 trace 8)
    /// are structural, not instability, and are skipped: |λ| below `zero_tol`.
    pub fn unstable_steps(&self, zero_tol: f64) -> Vec<usize> {
        (0..self.values.len())
            .filter(|&s| {
                self.traces
                    .iter()
                    .any(|t| t[s].norm() > zero_tol && t[s].re >= 0.0)
            })
            .collect()
    }
}

/// The mode a parameter's locus is drawn for when none is given: K_PP exists
/// only in position mode; everything else defaults to velocity mode (Fig. 7).
pub fn default_mode(param: &str) -> ReferenceMode {
    if param == "drive.kpp" {
        ReferenceMode::Position
    } else {
        ReferenceMode::Velocity
    }
}

/// `steps` values from `from` to `to` inclusive.
pub fn linspace(from: f64, to: f64, steps: usize) -> Vec<f64> {
    match steps {
        0 => Vec::new(),
        1 => vec![from],
        n => (0..n)
            .map(|i| from + (to - from) * i as f64 / (n - 1) as f64)
            .collect(),
    }
}

/// Sweeps `param` over `values`; each step's configuration is validated like
/// the file (a sweep into a negative mass is an error, not a plot).
pub fn sweep(
    source: &ConfigSource,
    overrides: &[Override],
    param: &str,
    mode: ReferenceMode,
    values: &[f64],
) -> Result<Locus, ConfigError> {
    let mut traces: Vec<Vec<Complex<f64>>> = Vec::new();
    for (step, &value) in values.iter().enumerate() {
        let mut all = overrides.to_vec();
        all.push(Override::number(param, value));
        let config = source.load(&all)?;
        let eig = linear::eigenvalues(&linear::mode_matrix(mode, &LinearParams::from(&config)));
        if step == 0 {
            traces = eig.into_iter().map(|e| vec![e]).collect();
            continue;
        }
        let predicted: Vec<Complex<f64>> = traces
            .iter()
            .map(|t| match t.as_slice() {
                [.., a, b] => b * 2.0 - a,
                [.., b] => *b,
                [] => Complex::new(0.0, 0.0),
            })
            .collect();
        let assignment = match_eigenvalues(&predicted, &eig);
        for (trace, &j) in traces.iter_mut().zip(&assignment) {
            trace.push(eig[j]);
        }
    }
    Ok(Locus {
        param: param.to_owned(),
        mode,
        values: values.to_vec(),
        traces,
    })
}

/// The assignment of `next` to `predicted` (index into `next` for each
/// prediction) that minimises the summed distance, exactly, by dynamic
/// programming over subsets. Systems here have at most 8 eigenvalues.
pub fn match_eigenvalues(predicted: &[Complex<f64>], next: &[Complex<f64>]) -> Vec<usize> {
    let n = predicted.len();
    assert_eq!(n, next.len(), "eigenvalue count is fixed by the mode");
    assert!(n <= 16, "subset DP is for small systems");
    let full = 1usize << n;
    // best[mask] = least cost of assigning the first popcount(mask) predictions
    // to the eigenvalues in mask.
    let mut best = vec![f64::INFINITY; full];
    let mut choice = vec![usize::MAX; full];
    best[0] = 0.0;
    for mask in 0..full {
        if !best[mask].is_finite() {
            continue;
        }
        let i = mask.count_ones() as usize;
        if i == n {
            continue;
        }
        for j in (0..n).filter(|j| mask & (1 << j) == 0) {
            let next_mask = mask | (1 << j);
            let cost = best[mask] + (predicted[i] - next[j]).norm();
            if cost < best[next_mask] {
                best[next_mask] = cost;
                choice[next_mask] = j;
            }
        }
    }
    let mut assignment = vec![0; n];
    let mut mask = full - 1;
    for i in (0..n).rev() {
        let j = choice[mask];
        assignment[i] = j;
        mask &= !(1 << j);
    }
    assignment
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matching_follows_crossing_eigenvalues_instead_of_resorting_them() {
        // Two real eigenvalues moving through each other: sorted order swaps,
        // the matched traces must not.
        let previous = [Complex::new(-1.0, 0.0), Complex::new(1.0, 0.0)];
        let next = [Complex::new(1.2, 0.0), Complex::new(-1.2, 0.0)];
        assert_eq!(match_eigenvalues(&previous, &next), vec![1, 0]);
    }

    #[test]
    fn matching_is_optimal_not_greedy() {
        // Greedy gives prediction 0 its nearest (0.1) and leaves prediction 1
        // with -0.2: total 0.1 + 0.5 = 0.6. The optimum swaps them: 0.2 + 0.2.
        let predicted = [Complex::new(0.0, 0.0), Complex::new(0.3, 0.0)];
        let next = [Complex::new(0.1, 0.0), Complex::new(-0.2, 0.0)];
        assert_eq!(match_eigenvalues(&predicted, &next), vec![1, 0]);
    }

    #[test]
    fn linspace_includes_both_ends() {
        assert_eq!(linspace(1.0, 3.0, 3), vec![1.0, 2.0, 3.0]);
        assert_eq!(linspace(5.0, 9.0, 1), vec![5.0]);
    }
}
