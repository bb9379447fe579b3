//! The 1977 report's figures against ridesweep, with the tolerances that
//! `reference/RECONSTRUCTION.md` states for this parameter set (its table of
//! "report" vs "this parameter set"), never tolerances fitted to our output.
use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::design::lqr;
use ridesweep::study::report::paper_values;
use ridesweep::study::{study, system, StudyOptions};
use ridesweep::vehicle::file::Vehicle;
use ridesweep::vehicle::statespace::{outputs, Suspension};

fn paper(id: &str) -> f64 {
    paper_values()
        .into_iter()
        .find(|p| p.id == id)
        .unwrap_or_else(|| panic!("no paper value {id}"))
        .value
}

fn round(x: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (x * s).round() / s
}

/// `got` agrees with a value printed to `digits` decimals: within half a unit of
/// the last printed digit (plus 1e-3 of that half unit for independent rounding).
fn printed(got: f64, want: f64, digits: i32, what: &str) {
    let half = 0.5 * 10f64.powi(-digits) * (1.0 + 1e-3);
    assert!(
        (got - want).abs() <= half,
        "{what}: {got} vs printed {want}"
    );
}

fn within(got: f64, want: f64, rel: f64, what: &str) {
    assert!(
        ((got - want) / want).abs() <= rel,
        "{what}: {got} vs {want} (allowed {:.0} %)",
        rel * 100.0
    );
}

#[test]
fn rigid_modes_and_mode_ratios_match_table_i_to_the_printed_digits() {
    let v = Vehicle::tracv_1977();
    let s = study(&v, Suspension::Rigid, &StudyOptions::defaults(&v)).unwrap();
    let m = s.oscillatory();
    let (hi, lo) = (m[0], m[1]);
    assert_eq!(round(hi.re, 2), paper("rigid.mode_high_re"));
    assert_eq!(round(hi.im, 2), paper("rigid.mode_high_im"));
    assert_eq!(
        round(hi.ratio_mag.unwrap(), 2),
        paper("rigid.mode_high_ratio_mag")
    );
    assert_eq!(
        round(hi.ratio_deg.unwrap(), 1),
        paper("rigid.mode_high_ratio_deg")
    );
    assert_eq!(round(lo.re, 3), paper("rigid.mode_low_re"));
    assert_eq!(round(lo.im, 2), paper("rigid.mode_low_im"));
    assert_eq!(
        round(lo.ratio_mag.unwrap(), 2),
        paper("rigid.mode_low_ratio_mag")
    );
    assert_eq!(
        round(lo.ratio_deg.unwrap(), 2),
        paper("rigid.mode_low_ratio_deg")
    );
    assert_eq!(round(hi.period_s.unwrap(), 2), paper("rigid.period_high_s"));
    assert_eq!(round(lo.period_s.unwrap(), 2), paper("rigid.period_low_s"));
    // Damping: RECONSTRUCTION.md gives 0.22 and 0.08 for these (exact) eigenvalues;
    // the report prints 0.24 (and 0.23 in its text).
    assert_eq!(round(hi.damping, 2), 0.22);
    assert_eq!(round(lo.damping, 2), paper("rigid.damping_low"));
}

#[test]
fn rigid_rms_is_the_calibrated_value() {
    let v = Vehicle::tracv_1977();
    let s = study(&v, Suspension::Rigid, &StudyOptions::defaults(&v)).unwrap();
    assert_eq!(
        round(s.rms_of("accel_g_cg").unwrap(), 3),
        paper("rigid.rms_accel_cg_g")
    );
    assert_eq!(round(s.rms_of("accel_g_rear").unwrap(), 3), 0.084);
}

#[test]
fn passive_modes_are_where_table_ii_puts_them() {
    let v = Vehicle::tracv_1977();
    let s = study(&v, Suspension::Passive, &StudyOptions::defaults(&v)).unwrap();
    let m = s.oscillatory();
    assert_eq!(
        round(m[0].period_s.unwrap(), 2),
        paper("passive.period_high_s")
    );
    assert_eq!(round(m[0].damping, 2), paper("passive.damping_high"));
    assert_eq!(
        round(m[1].period_s.unwrap(), 1),
        paper("passive.period_low_s")
    );
    assert_eq!(round(m[1].damping, 2), paper("passive.damping_low"));
    // rms winglet deflections: 0.0151 / 0.000489 rad with this parameter set.
    assert_eq!(round(s.rms_of("dw_rad_dw1").unwrap(), 4), 0.0151);
    assert_eq!(round(s.rms_of("dw_rad_dw2").unwrap(), 6), 0.000489);
}

#[test]
fn lqr_gains_match_table_iv_within_the_reconstruction_spread() {
    let v = Vehicle::tracv_1977();
    let l = lqr::design(&v, &v.weights).unwrap();
    assert!(
        l.riccati.relative_residual < 1e-10,
        "residual {}",
        l.riccati.relative_residual
    );
    assert!(l.riccati.closed_loop.iter().all(|z| z.re < 0.0));
    // RECONSTRUCTION.md: eight within 4 %, h_r->dw1 and theta_r->dw2 to the printed
    // -84.97 / -1.153, theta_r->dw1 and theta_ga'->dw1 within 11 %,
    // theta_v'->dw2 12 %, theta_ga->dw1 22 % (whole percentages, so each bound is
    // the stated one plus the half percent it was rounded by).
    let tol = [
        ("hv_dot", 0.045, 0.045),
        ("thv_dot", 0.045, 0.125),
        ("hr", 0.045, 0.045),
        ("thr", 0.115, 0.045),
        ("thga_dot", 0.115, 0.045),
        ("thga", 0.225, 0.045),
    ];
    for (col, (state, t1, t2)) in tol.iter().enumerate() {
        within(
            l.gains[(0, col)],
            paper(&format!("active.gain_{state}_dw1")),
            *t1,
            &format!("{state}->dw1"),
        );
        within(
            l.gains[(1, col)],
            paper(&format!("active.gain_{state}_dw2")),
            *t2,
            &format!("{state}->dw2"),
        );
    }
    assert_eq!(round(l.gains[(0, 2)], 2), -84.97);
    assert_eq!(round(l.gains[(1, 3)], 3), -1.153);
}

#[test]
fn active_periods_gaps_and_blind_accelerations() {
    let v = Vehicle::tracv_1977();
    let opt = StudyOptions::defaults(&v);
    let a = study(&v, Suspension::Active, &opt).unwrap();
    let m = a.oscillatory();
    // 6.14 s and 14.65 s, zeta 0.70, against the report's 6.19 / 15.24 s.
    assert_eq!(round(m[0].period_s.unwrap(), 2), 6.14);
    assert_eq!(round(m[1].period_s.unwrap(), 2), 14.65);
    within(
        m[0].period_s.unwrap(),
        paper("active.period_high_s"),
        0.01,
        "active high period",
    );
    within(
        m[1].period_s.unwrap(),
        paper("active.period_low_s"),
        0.04,
        "active low period",
    );
    for mode in &m {
        assert_eq!(round(mode.damping, 2), 0.70);
    }
    // Gaps 0.206 / 0.318 in against 0.218 / 0.327 in.
    assert_eq!(round(a.rms_of("gap_in_le").unwrap(), 3), 0.206);
    assert_eq!((a.rms_of("gap_in_te").unwrap() * 1000.0).round(), 318.0);
    within(
        a.rms_of("gap_in_le").unwrap(),
        paper("active.rms_gap_le_in"),
        0.06,
        "gap LE",
    );
    within(
        a.rms_of("gap_in_te").unwrap(),
        paper("active.rms_gap_te_in"),
        0.03,
        "gap TE",
    );
    // Partially blind: 0.0179 / 0.0260 g against 0.017 / 0.026 g.
    let b = study(&v, Suspension::Blind, &opt).unwrap();
    assert_eq!(round(b.rms_of("accel_g_cg").unwrap(), 4), 0.0179);
    assert_eq!(round(b.rms_of("accel_g_rear").unwrap(), 4), 0.0260);
    within(
        b.rms_of("accel_g_cg").unwrap(),
        paper("blind.rms_accel_cg_g"),
        0.06,
        "blind c.g.",
    );
    within(
        b.rms_of("accel_g_rear").unwrap(),
        paper("blind.rms_accel_rear_g"),
        0.01,
        "blind rear",
    );
}

#[test]
fn lyapunov_rms_equals_the_integrated_psd_for_every_suspension() {
    let v = Vehicle::tracv_1977();
    let opt = StudyOptions::defaults(&v);
    for s in Suspension::ALL {
        let sys = system(&v, s, &opt).unwrap();
        let (cov, res) = sys.covariance().unwrap();
        assert!(res < 1e-10, "{s}: Lyapunov residual {res}");
        let fr = sys.frequency_response(v.flight.tau_dynamic_s);
        for out in outputs(&v, &sys, &v.stations) {
            let lyap = out.rms(&cov).powi(2);
            let psd = out.mean_square(&fr, 0.0, f64::INFINITY, 1e-10).unwrap();
            assert!(
                ((psd - lyap) / lyap).abs() < 1e-6,
                "{s} {}: {psd} vs {lyap}",
                out.name
            );
        }
    }
}

#[test]
fn bands_sum_to_the_integral_over_their_span_and_nearly_to_the_total() {
    let v = Vehicle::tracv_1977();
    let opt = StudyOptions::defaults(&v);
    for s in Suspension::ALL {
        let st = study(&v, s, &opt).unwrap();
        let fr = st.system.frequency_response(v.flight.tau_dynamic_s);
        for seat in &st.iso {
            let out = st
                .outputs
                .iter()
                .find(|o| o.name == format!("accel_g_{}", seat.station.name))
                .unwrap();
            let (lo, hi) = (seat.bands[0].lo_hz, seat.bands.last().unwrap().hi_hz);
            let span = out.mean_square(&fr, lo, hi, 1e-11).unwrap();
            assert!(
                ((seat.band_sum_g2 - span) / span).abs() < 1e-7,
                "{s} {}",
                seat.station.name
            );
            let total = st.rms_of(&out.name).unwrap().powi(2);
            assert!(seat.band_sum_g2 <= total * (1.0 + 1e-9));
            if s == Suspension::Rigid && seat.station.name == "cg" {
                // RECONSTRUCTION.md: the bands over 0.1-80 Hz give back 0.1210 g.
                assert_eq!(round(seat.band_sum_g2.sqrt(), 4), 0.1210);
            }
        }
    }
}

#[test]
fn iso_ratios_match_the_reconstruction() {
    let v = Vehicle::tracv_1977();
    let mut opt = StudyOptions::defaults(&v);
    let worst = |opt: &StudyOptions, s: Suspension| {
        let st = study(&v, s, opt).unwrap();
        let seat = st
            .iso
            .iter()
            .find(|i| i.station.name == "cg")
            .unwrap()
            .clone();
        let i = seat.comparison.worst_band.unwrap();
        (
            seat.comparison.worst_ratio.unwrap(),
            seat.bands[i].nominal_hz,
        )
    };
    // Rigid c.g.: 1.01 against the 1 h reduced-comfort boundary, at 1 Hz.
    let (r, f) = worst(&opt, Suspension::Rigid);
    printed(r, 1.01, 2, "rigid c.g. vs 1 h reduced comfort");
    assert_eq!(f, 1.0);
    // Active c.g.: 0.01, "about two decades below the specifications".
    printed(worst(&opt, Suspension::Active).0, 0.01, 2, "active c.g.");
    // Rigid c.g. against 8 h reduced comfort: RECONSTRUCTION.md prints 3.77; the same
    // 1 Hz band against a boundary 1.18/0.315 times lower gives 3.765 here (the
    // 1 h ratio is 1.0050, at the rounding edge of its printed 1.01). Check the
    // scaling exactly and the value to 0.2 %.
    opt.exposure = Exposure::H8;
    opt.boundary = Boundary1978::ReducedComfort;
    let (r8, f8) = worst(&opt, Suspension::Rigid);
    assert_eq!(f8, 1.0);
    assert!((r8 / r - 1.18 / 0.315).abs() < 1e-12, "{r8} / {r}");
    within(r8, 3.77, 0.002, "rigid c.g. vs 8 h reduced comfort");
}

#[test]
fn unit_intensity_gives_the_uncalibrated_rms_and_k_scales_it() {
    // RECONSTRUCTION.md: with k = 1 the rigid c.g. rms is 0.0431 g; k scales rms linearly.
    let mut v = Vehicle::tracv_1977();
    v.guideway.rms_scale = 1.0;
    let s = study(&v, Suspension::Rigid, &StudyOptions::defaults(&v)).unwrap();
    let one = s.rms_of("accel_g_cg").unwrap();
    assert_eq!(round(one, 4), 0.0431);
    v.guideway.rms_scale = 2.81;
    let s = study(&v, Suspension::Rigid, &StudyOptions::defaults(&v)).unwrap();
    assert!((s.rms_of("accel_g_cg").unwrap() / one - 2.81).abs() < 1e-12);
}
