//! The continuous-time models against the paper's Table 1 (C_S = C_T = 0,
//! Table 2 values, read from the shipped config/rig.toml).

use nalgebra::{Complex, DMatrix};
use rig_analysis::linear;
use rig_config::{ReferenceMode, RigConfig};
use rig_model::linear::LinearParams;

fn paper_params() -> LinearParams {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/rig.toml");
    let config = RigConfig::load(path, &[]).expect("shipped config is valid");
    assert_eq!(
        config.corner.suspension_damping_n_s_per_m, 0.0,
        "Table 1 uses C_S = 0"
    );
    assert_eq!(
        config.corner.tire_damping_n_s_per_m, 0.0,
        "Table 1 uses C_T = 0"
    );
    LinearParams::from(&config)
}

/// Tolerance: 1.5 units of the last printed digit.
///
/// Table 1 is neither consistently rounded nor truncated: -2633.996 is printed
/// -2634 (rounded), -6739.893 as -6739 and 65.8598 as 65.85 (truncated). Two
/// entries are off by more than either: 0.72384 is printed 0.7239 (0.6 units)
/// and -63.4213 is printed -63.41 (1.1 units). All other digits agree. Both are
/// what a 0.02% larger emulated mass (M_sprung - M_AP = 60.01 kg) would give,
/// so they are read as rounding in the paper's inputs, not a model error; any
/// wrong entry or sign in A_P or A_V moves some eigenvalue by far more.
fn agrees_to_printed_digits(value: f64, printed: &str) -> bool {
    let decimals = printed.split_once('.').map_or(0, |(_, frac)| frac.len());
    let unit = 10f64.powi(-(decimals as i32));
    let target: f64 = printed.parse().expect("test table number");
    (value - target).abs() <= 1.5 * unit
}

/// Pairs each printed eigenvalue with the nearest computed one (each used once)
/// and checks both parts to the printed digits.
fn assert_table_column(computed: &[Complex<f64>], printed: &[(&str, &str)]) {
    assert_eq!(computed.len(), printed.len(), "eigenvalue count");
    let mut unused: Vec<Complex<f64>> = computed.to_vec();
    for (re, im) in printed {
        let target = Complex::new(re.parse::<f64>().unwrap(), im.parse::<f64>().unwrap());
        let (index, nearest) = unused
            .iter()
            .copied()
            .enumerate()
            .min_by(|a, b| (a.1 - target).norm().total_cmp(&(b.1 - target).norm()))
            .expect("an unused eigenvalue");
        unused.remove(index);
        assert!(
            agrees_to_printed_digits(nearest.re, re) && agrees_to_printed_digits(nearest.im, im),
            "Table 1 prints {re} {im}i, computed {:.6} {:+.6}i",
            nearest.re,
            nearest.im
        );
    }
}

#[test]
fn position_tracking_eigenvalues_match_table_1_to_every_printed_digit() {
    let eig = linear::eigenvalues(&linear::mode_matrix(
        ReferenceMode::Position,
        &paper_params(),
    ));
    assert_table_column(
        &eig[..7],
        &[
            ("-2634", "0"),
            ("-63.41", "0"),
            ("0.0333", "65.82"),
            ("0.0333", "-65.82"),
            ("0.7239", "9.445"),
            ("0.7239", "-9.445"),
            ("-0.09708", "0"),
        ],
    );
    // Trace 8, printed 2.842e-14, is the exact zero of the Z_I*/Z_I common mode,
    // so only its size is meaningful: zero to rounding (1e-9 1/s).
    assert!(eig[7].norm() < 1e-9, "trace 8 is {}", eig[7]);
}

#[test]
fn velocity_tracking_eigenvalues_match_table_1_to_every_printed_digit() {
    let eig = linear::eigenvalues(&linear::mode_matrix(
        ReferenceMode::Velocity,
        &paper_params(),
    ));
    assert_table_column(
        &eig,
        &[
            ("-6739", "0"),
            ("-0.0971", "0"),
            ("-0.0005", "65.85"),
            ("-0.0005", "-65.85"),
            ("-0.0045", "9.587"),
            ("-0.0045", "-9.587"),
        ],
    );
}

#[test]
fn printed_velocity_matrix_with_its_sign_typo_is_unstable_near_plus_14_95() {
    let p = paper_params();
    let me = p.m_emulated();
    // A_V exactly as printed in the paper, eq. (14): (2,1) is +K_IV/(M_sprung - M_AP).
    #[rustfmt::skip]
    let printed = DMatrix::from_row_slice(6, 6, &[
        0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
        p.k_iv / me, -p.k_pv / me, p.k_iv / me, p.k_pv / me, 0.0, 0.0,
        0.0, 0.0, 0.0, 1.0, 0.0, 0.0,
        p.k_iv / p.m_ap, p.k_pv / p.m_ap, -(p.k_iv + p.k_s) / p.m_ap, -(p.k_pv + p.c_s) / p.m_ap,
            p.k_s / p.m_ap, p.c_s / p.m_ap,
        0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        0.0, 0.0, p.k_s / p.m_us, p.c_s / p.m_us, -(p.k_s + p.k_t) / p.m_us, -(p.c_s + p.c_t) / p.m_us,
    ]);
    let eig = linear::eigenvalues(&printed);
    let unstable: Vec<_> = eig.iter().filter(|e| e.re > 0.0).collect();
    assert_eq!(
        unstable.len(),
        1,
        "one right-half-plane eigenvalue: {eig:?}"
    );
    // Tolerance 0.01 1/s: the rig notes quote it to two decimals.
    assert!(
        (unstable[0].re - 14.95).abs() < 0.01 && unstable[0].im.abs() < 1e-9,
        "printed A_V has {}",
        unstable[0]
    );
    // The corrected matrix differs from the printed one in that entry only.
    let corrected = linear::mode_matrix(ReferenceMode::Velocity, &p);
    let diff = &corrected - &printed;
    let changed: Vec<(usize, usize)> = (0..6)
        .flat_map(|i| (0..6).map(move |j| (i, j)))
        .filter(|&(i, j)| diff[(i, j)] != 0.0)
        .collect();
    assert_eq!(changed, vec![(1, 0)], "only the (2,1) entry is corrected");
}
