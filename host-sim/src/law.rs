//! The control laws the host can close the loop with, behind one object-safe trait: the paper's
//! controller in f64 or f32 (the `ctrl` crate, unchanged), the same with lambda_hat and h_hat
//! frozen, and PD with gravity compensation from the true model.

use ctrl::{AnyBasis, CentresBasis, Controller, GridBasis, Real, Reference};
use cycle::{ControlLaw, Duration, LawOutput};
use manipulator::{Dynamics, TwoLinkArm};

use crate::scenario::{JOINTS, MAX_CENTRES, PdGains, Precision, RbfSpec, Scenario};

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

struct Paper<T: Real, const N: usize, B: ctrl::Basis<T, JOINTS, N>> {
    controller: Controller<T, JOINTS, N, B>,
    reference: Reference<JOINTS>,
}

impl<T: Real, const N: usize, B: ctrl::Basis<T, JOINTS, N>> ControlLaw<JOINTS> for Paper<T, N, B> {
    fn step(&mut self, t: Duration, q: &[f32; JOINTS], q_dot: &[f32; JOINTS]) -> LawOutput<JOINTS> {
        let t_s = t.as_secs_f64();
        let r = self.reference.sample::<T>(t_s);
        let to_t = |x: f32| T::lit(f64::from(x));
        let out = self
            .controller
            .step(T::lit(t_s), &q.map(to_t), &q_dot.map(to_t), &r);
        let f = |x: T| x.to_f64() as f32;
        LawOutput {
            command_nm: out.command_nm.map(f),
            fault: out.fault,
            h_hat: out.joints.map(|d| f(d.h_hat_nm)),
            lambda_hat: out.joints.map(|d| f(d.lambda_hat)),
            w_norm: self.controller.w_norm().map(f),
        }
    }
}

struct Pd {
    arm: TwoLinkArm<f64>,
    gains: PdGains,
    drives: f64,
    reference: Reference<JOINTS>,
}

impl ControlLaw<JOINTS> for Pd {
    fn step(&mut self, t: Duration, q: &[f32; JOINTS], q_dot: &[f32; JOINTS]) -> LawOutput<JOINTS> {
        let r = self.reference.sample::<f64>(t.as_secs_f64());
        let q = q.map(f64::from);
        let g = self.arm.gravity(&q);
        let command_nm = core::array::from_fn(|i| {
            let e = q[i] - r.q_rad[i];
            let e_dot = f64::from(q_dot[i]) - r.q_dot_rad_s[i];
            ((g[i] - self.gains.kp_nm_rad[i] * e - self.gains.kd_nm_s_rad[i] * e_dot) / self.drives)
                as f32
        });
        LawOutput {
            command_nm,
            fault: None,
            h_hat: [0.0; JOINTS],
            lambda_hat: [(1.0 / self.drives) as f32; JOINTS],
            w_norm: [0.0; JOINTS],
        }
    }
}

/// A law the cycle can call, boxed so the controller can be chosen at run time.
pub type BoxedLaw = Box<dyn ControlLaw<JOINTS>>;

fn paper_law<T: Real>(s: &Scenario, cfg: ctrl::Config<f64, JOINTS>) -> Result<BoxedLaw, String> {
    let cfg = cfg.cast::<T>();
    let e0 = s.e0_rad().map(T::lit);
    let msg = |e: ctrl::ConfigError| crate::scenario::config_error_message(&e);
    Ok(match &s.rbf {
        RbfSpec::Grid { levels, width } => {
            let l: Vec<T> = levels.iter().map(|x| T::lit(*x)).collect();
            let g = GridBasis::new(&l, T::lit(*width)).map_err(msg)?;
            match levels.len() {
                1 => Box::new(Paper::<T, 1, _> {
                    controller: Controller::new(cfg, g, e0).map_err(msg)?,
                    reference: s.reference,
                }),
                2 => Box::new(Paper::<T, 256, _> {
                    controller: Controller::new(cfg, g, e0).map_err(msg)?,
                    reference: s.reference,
                }),
                3 => Box::new(Paper::<T, 6561, _> {
                    controller: Controller::new(cfg, g, e0).map_err(msg)?,
                    reference: s.reference,
                }),
                n => {
                    return Err(format!(
                        "controller.rbf.levels: {n} levels are not supported (1 to 3)"
                    ));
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
            Box::new(Paper::<T, MAX_CENTRES, _> {
                controller: Controller::new(cfg, basis, e0).map_err(msg)?,
                reference: s.reference,
            })
        }
    })
}

/// Builds the law `kind` for scenario `s` in `precision`.
///
/// # Errors
/// A message naming the scenario field when the controller rejects its configuration, or when
/// `pd` is asked for and the scenario has no `[baseline_pd]`.
pub fn build(s: &Scenario, kind: ControllerKind, precision: Precision) -> Result<BoxedLaw, String> {
    let mut cfg = s.controller;
    match kind {
        ControllerKind::Pd => {
            let gains = s.baseline_pd.ok_or_else(|| {
                "--controller pd needs a [baseline_pd] table in the scenario".to_string()
            })?;
            return Ok(Box::new(Pd {
                arm: s.arm,
                gains,
                drives: s.drives_per_joint() as f64,
                reference: s.reference,
            }));
        }
        ControllerKind::Frozen => {
            for j in &mut cfg.joints {
                j.c = 0.0;
                j.h_gain = 0.0;
            }
        }
        ControllerKind::Paper => {}
    }
    match precision {
        Precision::F64 => paper_law::<f64>(s, cfg),
        Precision::F32 => paper_law::<f32>(s, cfg),
    }
}
