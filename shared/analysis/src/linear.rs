//! Continuous-time linear models of the rig with sprung-mass emulation, eqs. (2)-(15).
//!
//! # Sign convention
//!
//! - Every vertical coordinate (Z*, Z_SP, Z_US) is positive up, with zero where
//!   the springs are unloaded; gravity acts as -g.
//! - F_A is the actuator's force on the adapter plate, positive up (eq. 4).
//! - The load cell reads compression positive, so F_LC = -F_A.
//! - The emulated mass (M_sprung - M_AP) feels the reaction of the actuator force:
//!   (M_sprung - M_AP) Z*'' = F_LC - (M_sprung - M_AP) g = -F_A - (M_sprung - M_AP) g.
//!
//! This is eq. (2) with F_A read as the load-cell force F_LC, as the paper's text
//! prescribes ("F_A in equation (2) is replaced by load cell measurement F_LC").
//! With it, A_P (printed transposed) and A_V reproduce Table 1 to every printed
//! digit; the printed A_V has the wrong sign on its (2,1) entry, +K_IV instead of
//! -K_IV, and would have an unstable eigenvalue near +14.95 1/s.

use nalgebra::{Complex, DMatrix, DVector, SMatrix, SVector};

use rig_config::ReferenceMode;
pub use rig_model::linear::{LinearParams, static_positions};

/// Position-tracking closed loop, eq. (10).
/// State X_P = [Z_I*, Z*, Z*', Z_I, Z_SP, Z_SP', Z_US, Z_US'] (eq. 9).
pub type PositionMatrix = SMatrix<f64, 8, 8>;
/// Velocity-tracking closed loop, eq. (14).
/// State X_V = [Z*, Z*', Z_SP, Z_SP', Z_US, Z_US'] (eq. 15).
pub type VelocityMatrix = SMatrix<f64, 6, 6>;

/// A_P of eq. (10), from eqs. (2)-(4) and (8), in the row layout of X_P.
/// The paper prints its transpose.
pub fn position_matrix(p: &LinearParams) -> PositionMatrix {
    let me = p.m_emulated();
    let (kpp, kpv, kiv) = (p.k_pp, p.k_pv, p.k_iv);
    // F_A of eq. (8) as a row over X_P.
    let f_a = [
        kiv * kpp,
        kpv * kpp,
        0.0,
        -kiv * kpp,
        -(kpv * kpp + kiv),
        -kpv,
        0.0,
        0.0,
    ];
    let mut a = PositionMatrix::zeros();
    a[(0, 1)] = 1.0; // Z_I*' = Z*
    a[(1, 2)] = 1.0; // Z*'' integrates to Z*'
    a[(3, 4)] = 1.0; // Z_I' = Z_SP
    a[(4, 5)] = 1.0;
    a[(6, 7)] = 1.0;
    for (j, f) in f_a.iter().enumerate() {
        a[(2, j)] = -f / me; // emulated mass, reaction of F_A
        a[(5, j)] = f / p.m_ap; // adapter plate, eq. (4)
    }
    add_suspension_and_tire(&mut a, p, 4, 6);
    a
}

/// B_P of eq. (10): gravity on the three masses.
pub fn position_gravity(p: &LinearParams) -> SVector<f64, 8> {
    SVector::<f64, 8>::from([0.0, 0.0, -p.g, 0.0, 0.0, -p.g, 0.0, -p.g])
}

/// A_V of eq. (14), from eqs. (2)-(4) and (13), with the sign of the (2,1) entry
/// corrected (see the module docs).
pub fn velocity_matrix(p: &LinearParams) -> VelocityMatrix {
    let me = p.m_emulated();
    // F_A of eq. (13) as a row over X_V.
    let f_a = [p.k_iv, p.k_pv, -p.k_iv, -p.k_pv, 0.0, 0.0];
    let mut a = VelocityMatrix::zeros();
    a[(0, 1)] = 1.0;
    a[(2, 3)] = 1.0;
    a[(4, 5)] = 1.0;
    for (j, f) in f_a.iter().enumerate() {
        a[(1, j)] = -f / me;
        a[(3, j)] = f / p.m_ap;
    }
    add_suspension_and_tire(&mut a, p, 2, 4);
    a
}

/// B_V of eq. (14).
pub fn velocity_gravity(p: &LinearParams) -> SVector<f64, 6> {
    SVector::<f64, 6>::from([0.0, -p.g, 0.0, -p.g, 0.0, -p.g])
}

/// Adds the suspension force on the plate (eq. 4) and the suspension and tire
/// forces on the unsprung mass (eq. 3). `sp` and `us` index Z_SP and Z_US; their
/// velocities follow them.
fn add_suspension_and_tire<const N: usize>(
    a: &mut SMatrix<f64, N, N>,
    p: &LinearParams,
    sp: usize,
    us: usize,
) {
    let (sp_v, us_v) = (sp + 1, us + 1);
    a[(sp_v, sp)] -= p.k_s / p.m_ap;
    a[(sp_v, sp_v)] -= p.c_s / p.m_ap;
    a[(sp_v, us)] += p.k_s / p.m_ap;
    a[(sp_v, us_v)] += p.c_s / p.m_ap;
    a[(us_v, sp)] = p.k_s / p.m_us;
    a[(us_v, sp_v)] = p.c_s / p.m_us;
    a[(us_v, us)] = -(p.k_s + p.k_t) / p.m_us;
    a[(us_v, us_v)] = -(p.c_s + p.c_t) / p.m_us;
}

/// The closed-loop matrix of either mode as a dynamic matrix.
pub fn mode_matrix(mode: ReferenceMode, p: &LinearParams) -> DMatrix<f64> {
    match mode {
        ReferenceMode::Position => {
            let a = position_matrix(p);
            DMatrix::from_iterator(8, 8, a.iter().copied())
        }
        ReferenceMode::Velocity => {
            let a = velocity_matrix(p);
            DMatrix::from_iterator(6, 6, a.iter().copied())
        }
    }
}

/// Eigenvalues, conjugate pairs adjacent with the positive imaginary part first,
/// in descending modulus (the fast modes first, as in Table 1).
pub fn eigenvalues(a: &DMatrix<f64>) -> Vec<Complex<f64>> {
    let mut eig: Vec<Complex<f64>> = a.complex_eigenvalues().iter().copied().collect();
    sort_eigenvalues(&mut eig);
    eig
}

/// Sorts by descending modulus; within a conjugate pair, +im first.
pub fn sort_eigenvalues(eig: &mut [Complex<f64>]) {
    eig.sort_by(|x, y| {
        let (mx, my) = (x.norm(), y.norm());
        // Members of a conjugate pair share a modulus to rounding; do not let
        // rounding split them.
        if (mx - my).abs() <= 1e-9 * mx.max(my) {
            y.im.total_cmp(&x.im)
        } else {
            my.total_cmp(&mx)
        }
    });
}

/// The largest real part: the system is asymptotically stable iff it is < 0.
pub fn spectral_abscissa(eig: &[Complex<f64>]) -> f64 {
    eig.iter().map(|e| e.re).fold(f64::NEG_INFINITY, f64::max)
}

/// The static equilibrium of a mode: the state where every physical derivative
/// vanishes, solved from A x + B = 0.
///
/// Velocity mode: A_V is invertible and x = -A_V^-1 B_V.
///
/// Position mode: Z_I* and Z_I are integrals of positions that are not zero at
/// rest, so they ramp at equal rates and only Z_I* - Z_I settles (that common
/// drift is Table 1's ~0 eigenvalue). The equilibrium is therefore solved with
/// the two integrator rows replaced by their difference (Z* - Z_SP = 0) and the
/// gauge Z_I = 0.
pub fn equilibrium(mode: ReferenceMode, p: &LinearParams) -> Option<DVector<f64>> {
    let mut a = mode_matrix(mode, p);
    let mut b = match mode {
        ReferenceMode::Velocity => DVector::from_iterator(6, velocity_gravity(p).iter().copied()),
        ReferenceMode::Position => DVector::from_iterator(8, position_gravity(p).iter().copied()),
    };
    if mode == ReferenceMode::Position {
        let difference = a.row(0) - a.row(3);
        a.set_row(0, &difference);
        b[0] -= b[3];
        a.row_mut(3).fill(0.0);
        a[(3, 3)] = 1.0;
        b[3] = 0.0;
    }
    let x = a.clone().lu().solve(&(-&b))?;
    let residual = (&a * &x + &b).norm();
    (residual.is_finite() && residual <= 1e-9 * (1.0 + b.norm())).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> LinearParams {
        LinearParams {
            m_sprung: 150.0,
            m_ap: 90.0,
            m_us: 40.0,
            k_s: 15140.0,
            c_s: 0.0,
            k_t: 158000.0,
            c_t: 0.0,
            k_pp: 24.168,
            k_pv: 242640.0,
            k_iv: 23556.0,
            g: 9.81,
        }
    }

    #[test]
    fn velocity_equilibrium_from_b_is_the_closed_form_static_deflection() {
        let p = paper();
        let x = equilibrium(ReferenceMode::Velocity, &p).expect("A_V is invertible");
        let (z_sp, z_us) = static_positions(&p);
        // Tolerance: 1e-9 m, far below any physical meaning, above rounding.
        assert!((x[2] - z_sp).abs() < 1e-9, "Z_SP {} vs {z_sp}", x[2]);
        assert!((x[4] - z_us).abs() < 1e-9, "Z_US {} vs {z_us}", x[4]);
        // The velocity loop's integral (Z* - Z_SP, eq. 12) holds the emulated
        // weight: K_IV (Z* - Z_SP) = F_A = -(M_sprung - M_AP) g.
        let offset = -p.m_emulated() * p.g / p.k_iv;
        assert!(
            (x[0] - z_sp - offset).abs() < 1e-9,
            "Z* - Z_SP = {}",
            x[0] - z_sp
        );
        assert!(x[1].abs() < 1e-12 && x[3].abs() < 1e-12 && x[5].abs() < 1e-12);
    }

    #[test]
    fn position_equilibrium_exists_despite_the_singular_integrator_pair() {
        let p = paper();
        let x = equilibrium(ReferenceMode::Position, &p).expect("gauge-fixed system is regular");
        let (z_sp, z_us) = static_positions(&p);
        assert!((x[4] - z_sp).abs() < 1e-9);
        assert!((x[6] - z_us).abs() < 1e-9);
        assert!((x[1] - z_sp).abs() < 1e-9, "Z* equals Z_SP at rest");
        // The drive holds the emulated weight through its integral term, eq. (8):
        // K_IV (K_PP (Z_I* - Z_I) - Z_SP) = -(M_sprung - M_AP) g.
        let f_a = p.k_iv * (p.k_pp * (x[0] - x[3]) - x[4]);
        assert!((f_a + p.m_emulated() * p.g).abs() < 1e-6, "F_A = {f_a}");
    }
}
