//! The paper's controller: prescribed-performance, fixed-time adaptive neural control of an
//! n-joint manipulator whose joints are each driven by several redundant actuators that may get
//! stuck (Lai et al., *Mathematics* 2023, 11(13), 2925, equations \[15\]-\[50\]).
//!
//! # Layers
//!
//! | module | what | paper |
//! |---|---|---|
//! | [`bounds`] | prescribed bounds xi_1(t) < e(t) < xi_2(t), error transformation theta | \[25\]-\[28\] |
//! | [`virtual_control`] | virtual control alpha and its analytic derivative | \[33\]-\[34\] (+ C1) |
//! | [`rbf`] | Gaussian RBF basis S(Z), tensor grid or explicit centres | \[5\]-\[7\] |
//! | [`law`] | actual control tau_hat, actuator command v = lambda_hat tau_hat | \[49\], \[15\], \[20\] |
//! | [`adapt`] | adaptive laws for lambda_hat, h_hat, W_hat | \[45\], \[46\], \[50\] |
//! | [`controller`] | one sampled control period joining the above | docs/EQUATIONS.md, D |
//! | [`reference`](mod@reference) | sinusoidal reference q_d(t) with analytic derivatives | section 4.2 |
//!
//! # Invariants
//!
//! - `no_std`, no `alloc`: every array is sized by const generics (joints `J`, RBF nodes `N`),
//!   so a whole [`Controller`] can live in a `static`.
//! - Time is an argument: [`Controller::step`] takes `t_s` from the caller and integrates the
//!   adaptive laws with the nominal period of the configuration. Nothing here reads a clock.
//! - No panic on input: a non-finite measurement or reference latches
//!   [`Fault::NonFiniteInput`] and the command becomes zero until [`Controller::reset`].
//! - The scalar is generic ([`Real`]: `f32` on the MCU, `f64` on the host), one code for both.
//!
//! # Example
//!
//! ```
//! use ctrl::{Config, Controller, GridBasis, Reference};
//!
//! let cfg = Config::<f64, 2>::paper(1e-3);
//! let basis = GridBasis::new(&[-1.0, 1.0], 2.0).unwrap();
//! let reference = Reference::paper();
//! let r0 = reference.sample(0.0);
//! let q0 = [0.2, 1.8];
//! let e0 = [q0[0] - r0.q_rad[0], q0[1] - r0.q_rad[1]];
//! let mut c: Controller<f64, 2, 256> = Controller::new(cfg, basis, e0).unwrap();
//! let out = c.step(0.0, &q0, &[0.0, 0.0], &r0);
//! assert!(out.fault.is_none());
//! assert!(out.command_nm.iter().all(|v| v.is_finite()));
//! ```
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]
#![doc(test(attr(deny(unused_must_use))))]

pub mod adapt;
pub mod bounds;
pub mod config;
pub mod controller;
pub mod fault;
pub mod law;
pub mod rbf;
pub mod reference;
pub mod virtual_control;

pub use bounds::{BoundParams, BoundSample};
pub use config::{Config, ConfigError, JointConfig, K3Form};
pub use controller::{Controller, JointDiag, Output};
pub use fault::Fault;
pub use rbf::{AnyBasis, Basis, CentresBasis, GridBasis, MAX_GRID_LEVELS, NnPass};
pub use reference::{RefSample, Reference, Sinusoid, TickReference};

pub use scalar::{Real, exp_nonpos_f32, root_f32};

/// `sig^p(x) = |x|^p sign(x)` for p = 1/2 (the paper's Remark 1), zero at zero.
#[inline]
pub fn sig_half<T: Real>(x: T) -> T {
    let r = x.abs().root();
    if x < T::zero() { -r } else { r }
}
