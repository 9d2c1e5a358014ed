//! Choosing the control law at run time: the scenario's controller (the paper's, in `f64` or
//! `f32`, on any of the compiled RBF layouts), the frozen-compensation baseline, or PD with
//! gravity compensation from the true model. The laws themselves are `cycle::law`'s, the same
//! adapter the firmware runs; this module only picks the sizes and boxes the result.

use ctrl::{AnyBasis, CentresBasis, Controller, GridBasis, Real};
use cycle::{ControlLaw, Funnel, GravityModel, LawOutput, PaperLaw, PdLaw};
use manipulator::{Dynamics, TwoLinkArm};
use seam::Duration;

use crate::scenario::{JOINTS, MAX_CENTRES, Precision, RbfSpec, Scenario};

/// Which controller closes the loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// The paper's adaptive neural fault-tolerant controller.
    Paper,
    /// The paper's controller with lambda_hat and h_hat frozen at their initial values (c = 0,
    /// h_gain = 0): no fault compensation, the NN still adapts.
    Frozen,
    /// PD with gravity compensation from the true model, split evenly over the drives.
    Pd,
}

/// A law chosen at run time, in scalar `S`.
pub struct Boxed<S>(pub Box<dyn ControlLaw<JOINTS, Scalar = S> + Send>);

impl<S> std::fmt::Debug for Boxed<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Boxed(dyn ControlLaw)")
    }
}

impl<S: Real> ControlLaw<JOINTS> for Boxed<S> {
    type Scalar = S;

    #[inline]
    fn step(&mut self, t: Duration, q: &[f32; JOINTS], qd: &[f32; JOINTS]) -> LawOutput<S, JOINTS> {
        self.0.step(t, q, qd)
    }

    fn diagnostics(&self) -> [ctrl::JointDiag<S>; JOINTS] {
        self.0.diagnostics()
    }

    fn w_norm(&self) -> [S; JOINTS] {
        self.0.w_norm()
    }

    fn set_command_limits(&mut self, limits_nm: [f32; JOINTS]) {
        self.0.set_command_limits(limits_nm);
    }

    fn reinit_funnel(&mut self, joint: usize) -> bool {
        self.0.reinit_funnel(joint)
    }
}

/// The law of a run, in the precision it computes in.
#[derive(Debug)]
pub enum AnyLaw {
    /// Double precision (the paper's controller on the host, or the PD baseline).
    F64(Boxed<f64>),
    /// Single precision: what the Cortex-M4F runs.
    F32(Boxed<f32>),
}

/// The true arm's gravity, for the PD baseline (only a simulation can have it).
#[derive(Clone, Copy, Debug)]
struct TrueGravity(TwoLinkArm<f64>);

impl GravityModel<JOINTS> for TrueGravity {
    fn gravity_nm(&self, q_rad: &[f64; JOINTS]) -> [f64; JOINTS] {
        self.0.gravity(q_rad)
    }
}

fn boxed<S: Real, L: ControlLaw<JOINTS, Scalar = S> + Send + 'static>(law: L) -> Boxed<S> {
    Boxed(Box::new(law))
}

fn paper_law<T: Real + Send + 'static>(
    s: &Scenario,
    cfg: ctrl::Config<f64, JOINTS>,
) -> Result<Boxed<T>, String> {
    let cfg = cfg.cast::<T>();
    let e0 = s.e0_rad().map(T::lit);
    let msg = |e: ctrl::ConfigError| crate::scenario::config_error_message(&e);
    let r = &s.reference;
    Ok(match &s.rbf {
        RbfSpec::Grid { levels, width } => {
            let l: Vec<T> = levels.iter().map(|x| T::lit(*x)).collect();
            let g = GridBasis::new(&l, T::lit(*width)).map_err(msg)?;
            match levels.len() {
                1 => boxed(PaperLaw::new(
                    Controller::<T, JOINTS, 1>::new(cfg, g, e0).map_err(msg)?,
                    r,
                )),
                2 => boxed(PaperLaw::new(
                    Controller::<T, JOINTS, 256>::new(cfg, g, e0).map_err(msg)?,
                    r,
                )),
                3 => boxed(PaperLaw::new(
                    Controller::<T, JOINTS, 6561>::new(cfg, g, e0).map_err(msg)?,
                    r,
                )),
                n => {
                    return Err(format!("rbf.levels: {n} levels are not supported (1 to 3)"));
                }
            }
        }
        RbfSpec::Centres { centres, widths } => {
            let mut c = Box::new(CentresBasis::<T, JOINTS, MAX_CENTRES>::new());
            for (v, w) in centres.iter().zip(widths) {
                let z =
                    [[v[0], v[1]], [v[2], v[3]], [v[4], v[5]], [v[6], v[7]]].map(|b| b.map(T::lit));
                c.push(z, T::lit(*w)).map_err(msg)?;
            }
            let basis = AnyBasis::Centres(*c);
            boxed(PaperLaw::new(
                Controller::<T, JOINTS, MAX_CENTRES, _>::new(cfg, basis, e0).map_err(msg)?,
                r,
            ))
        }
    })
}

/// The funnel of scenario `s` in `T`: its reference and its prescribed bounds.
pub fn funnel<T: Real>(s: &Scenario) -> Funnel<T, JOINTS> {
    let cfg = s.controller.cast::<T>();
    Funnel::new(&s.reference, cfg.joints.map(|j| j.bounds))
}

/// Builds the law `kind` for scenario `s` in `precision` (the PD baseline always runs in `f64`).
///
/// # Errors
/// A message naming the scenario field when the controller rejects its configuration, or when
/// `pd` is asked for and the scenario has no `[baseline_pd]`.
pub fn build(s: &Scenario, kind: ControllerKind, precision: Precision) -> Result<AnyLaw, String> {
    let mut cfg = s.controller;
    match kind {
        ControllerKind::Pd => {
            let gains = s.baseline_pd.ok_or_else(|| {
                "--controller pd needs a [baseline_pd] table in the scenario".to_string()
            })?;
            return Ok(AnyLaw::F64(boxed(PdLaw::new(
                TrueGravity(s.arm),
                gains.kp_nm_rad,
                gains.kd_nm_s_rad,
                s.drives_per_joint(),
                funnel(s),
            ))));
        }
        ControllerKind::Frozen => {
            for j in &mut cfg.joints {
                j.c = 0.0;
                j.h_gain = 0.0;
            }
        }
        ControllerKind::Paper => {}
    }
    Ok(match precision {
        Precision::F64 => AnyLaw::F64(paper_law::<f64>(s, cfg)?),
        Precision::F32 => AnyLaw::F32(paper_law::<f32>(s, cfg)?),
    })
}
