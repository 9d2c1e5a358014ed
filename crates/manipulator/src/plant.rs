//! The simulated arm: J joints, M drives per joint, fixed-step RK4.
//!
//! At the start of each control period every drive turns its command into the torque it really
//! delivers (limit, faults); the joint receives the sum (\[11\], \[16\]: `tau_i = d_i v_i + h_i` when
//! the drives of a joint get the same command v_i). Those torques are held over the period (zero-
//! order hold, like a drive between two CAN commands) while the rigid-body dynamics are integrated
//! with `substeps` RK4 steps. A joint may be braked ([`Plant::set_brakes`]): it stands still
//! whatever its torque, and the others move as if it were fixed.

use crate::{Drive, Dynamics, Real};

/// Joint positions and velocities (a scenario's `[initial]`, feature `serde`).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(
        deny_unknown_fields,
        bound(deserialize = "[T; J]: serde::Deserialize<'de>")
    )
)]
pub struct PlantState<T, const J: usize> {
    /// q, rad.
    pub q_rad: [T; J],
    /// q_dot, rad/s.
    pub q_dot_rad_s: [T; J],
}

/// The torques held over one period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepTorques<T, const J: usize, const M: usize> {
    /// What each drive delivered, Nm.
    pub drive_nm: [[T; M]; J],
    /// What each joint received (the sum over its drives), Nm.
    pub joint_nm: [T; J],
}

/// The arm `A` with `M` drives on each of its `J` joints.
#[derive(Clone, Debug)]
pub struct Plant<T, A, const J: usize, const M: usize> {
    arm: A,
    state: PlantState<T, J>,
    drives: [[Drive<T>; M]; J],
    substeps: u32,
    brakes: [bool; J],
}

impl<T: Real, A: Dynamics<T, J>, const J: usize, const M: usize> Plant<T, A, J, M> {
    /// A plant starting at `state`, integrating each period with `substeps` RK4 steps (at least 1).
    pub fn new(arm: A, state: PlantState<T, J>, drives: [[Drive<T>; M]; J], substeps: u32) -> Self {
        Self {
            arm,
            state,
            drives,
            substeps: substeps.max(1),
            brakes: [false; J],
        }
    }

    /// Engages (true) or releases each joint's brake. An engaging brake stops its joint at once
    /// (a holding brake's slip and stopping time are not modelled).
    pub fn set_brakes(&mut self, engaged: [bool; J]) {
        for (v, on) in self.state.q_dot_rad_s.iter_mut().zip(engaged) {
            if on {
                *v = T::zero();
            }
        }
        self.brakes = engaged;
    }

    /// Which joints are braked.
    pub fn brakes(&self) -> [bool; J] {
        self.brakes
    }

    /// The current state.
    pub fn state(&self) -> &PlantState<T, J> {
        &self.state
    }

    /// The arm model.
    pub fn arm(&self) -> &A {
        &self.arm
    }

    /// The drives, by joint.
    pub fn drives(&self) -> &[[Drive<T>; M]; J] {
        &self.drives
    }

    /// Advances one control period of `dt_s` from time `t_s`: the drives deliver their
    /// `commands_nm[i][j]`, and the arm moves under the resulting joint torques.
    pub fn step(&mut self, t_s: T, commands_nm: &[[T; M]; J], dt_s: T) -> StepTorques<T, J, M> {
        let mut out = StepTorques {
            drive_nm: [[T::zero(); M]; J],
            joint_nm: [T::zero(); J],
        };
        for (((drives, cmds), delivered), joint) in self
            .drives
            .iter_mut()
            .zip(commands_nm)
            .zip(&mut out.drive_nm)
            .zip(&mut out.joint_nm)
        {
            for ((d, c), o) in drives.iter_mut().zip(cmds).zip(delivered) {
                *o = d.deliver(t_s, *c);
                *joint += *o;
            }
        }
        let h = dt_s / T::lit(f64::from(self.substeps));
        let (q, v) = if self.brakes.contains(&true) {
            self.braked_steps(&out.joint_nm, h)
        } else {
            self.arm.rk4_steps(
                &self.state.q_rad,
                &self.state.q_dot_rad_s,
                &out.joint_nm,
                h,
                self.substeps,
            )
        };
        self.state = PlantState {
            q_rad: q,
            q_dot_rad_s: v,
        };
        out
    }

    /// The period's substeps with some joint braked: plain RK4 through
    /// [`Dynamics::accel_held`]. Rare (a joint with no drive armed, after a stop), so kept out
    /// of line: on the MCU it costs flash, not the period.
    #[cold]
    #[inline(never)]
    fn braked_steps(&self, tau: &[T; J], h: T) -> ([T; J], [T; J]) {
        let (arm, held) = (&self.arm, &self.brakes);
        let (mut q, mut v) = (self.state.q_rad, self.state.q_dot_rad_s);
        for _ in 0..self.substeps {
            (q, v) =
                crate::dynamics::rk4_step_with(&q, &v, h, |q, v| arm.accel_held(q, v, tau, held));
        }
        (q, v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FaultKind, FaultWindow, TwoLinkArm};

    fn plant(substeps: u32) -> Plant<f64, TwoLinkArm<f64>, 2, 2> {
        let d = || Drive::new(50.0).unwrap();
        let state = PlantState {
            q_rad: [0.2, 1.8],
            q_dot_rad_s: [0.0, 0.0],
        };
        Plant::new(
            TwoLinkArm::paper(),
            state,
            [[d(), d()], [d(), d()]],
            substeps,
        )
    }

    /// With no torque and no friction, the energy of the swinging arm is conserved; RK4 at 10 kHz
    /// keeps it to 1e-9 over 2 s.
    #[test]
    fn free_swing_conserves_energy() {
        let mut p = plant(10);
        let energy = |p: &Plant<f64, TwoLinkArm<f64>, 2, 2>| {
            let a = p.arm();
            let s = p.state();
            let d = a.inertia(&s.q_rad);
            let v = s.q_dot_rad_s;
            let kin =
                0.5 * (d[0][0] * v[0] * v[0] + 2.0 * d[0][1] * v[0] * v[1] + d[1][1] * v[1] * v[1]);
            let (q1, q12) = (s.q_rad[0], s.q_rad[0] + s.q_rad[1]);
            let pot = a.g_m_s2
                * ((a.m1_kg * a.lc1_m + a.m2_kg * a.l1_m) * q1.sin()
                    + a.m2_kg * a.lc2_m * q12.sin());
            kin + pot
        };
        let e0 = energy(&p);
        for k in 0..2000 {
            p.step(k as f64 * 1e-3, &[[0.0; 2]; 2], 1e-3);
        }
        assert!(p.state().q_dot_rad_s[0].abs() > 0.1, "it really swung");
        assert!((energy(&p) - e0).abs() < 1e-9, "{} vs {}", energy(&p), e0);
    }

    #[test]
    fn joint_torque_is_the_sum_of_what_the_drives_deliver() {
        let mut p = plant(1);
        p.drives[0][1]
            .add_fault(FaultWindow {
                kind: FaultKind::Stuck { torque_nm: -5.0 },
                start_s: 5.0,
                end_s: Some(10.0),
            })
            .unwrap();
        let healthy = p.step(4.0, &[[3.0, 3.0], [1.0, 1.0]], 1e-3);
        assert_eq!(healthy.joint_nm, [6.0, 2.0]);
        let stuck = p.step(5.0, &[[3.0, 3.0], [1.0, 1.0]], 1e-3);
        // [16]: tau_1 = d_1 v_1 + h_1 = 1 * 3 + (-5)
        assert_eq!(stuck.joint_nm, [-2.0, 2.0]);
        assert_eq!(stuck.drive_nm[0], [3.0, -5.0]);
    }

    /// A braked joint stands still under any torque while the free one moves; released, it
    /// swings again (the closed form against the general solve: `two_link`'s tests).
    #[test]
    fn a_braked_joint_stands_still_and_the_other_moves_as_if_it_were_fixed() {
        let mut p = plant(10);
        p.set_brakes([true, false]);
        let q0 = p.state().q_rad;
        for k in 0..200 {
            p.step(k as f64 * 1e-3, &[[20.0, 20.0], [0.0, 0.0]], 1e-3);
        }
        assert_eq!(p.state().q_rad[0], q0[0]);
        assert_eq!(p.state().q_dot_rad_s[0], 0.0);
        assert!((p.state().q_rad[1] - q0[1]).abs() > 0.1, "joint 2 falls");
        // Released, it swings again from rest.
        p.set_brakes([false, false]);
        p.step(0.2, &[[0.0; 2]; 2], 1e-3);
        assert!(p.state().q_dot_rad_s[0] != 0.0);
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        let run = |sub: u32| {
            let mut p = plant(sub);
            for k in 0..500 {
                p.step(k as f64 * 1e-3, &[[1.0, 1.0], [0.5, 0.5]], 1e-3);
            }
            p.state().q_rad[1]
        };
        let (a, b, c) = (run(1), run(2), run(4));
        let ratio = (a - b) / (b - c);
        assert!((ratio - 16.0).abs() < 2.0, "ratio {ratio}");
    }
}
