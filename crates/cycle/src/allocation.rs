//! Re-allocation: a joint's torque over the drives that follow their commands.
//!
//! The paper sends one command v_i to every drive of joint i (\[15\]) and lets lambda_hat_i and
//! h_hat_i (\[45\], \[46\]) absorb a failed drive, at the price of an error bump while they adapt
//! and of a torque spike when the drive is repaired. Once the torque monitor
//! ([`crate::isolation`]) has named the drive, the cycle can do better: the joint still gets the
//! torque of its M drives all healthy, `M v_i`, now from the healthy ones, less what the isolated
//! ones are measured to deliver (their Get_Torques estimate). The law's model of the actuators
//! (\[19\] with d_i = M and h_i = 0, the model its estimates were adapting under before the fault)
//! stays true, so lambda_hat and h_hat carry on as they were: nothing is reset or rescaled.
//!
//! An isolated drive gets a small constant probe torque rather than zero: a repaired drive
//! follows it and clears its monitor, an idle or stuck one does not, which zero could not tell
//! apart. A drive that comes back into the share (cleared, or re-admitted after a recovery)
//! enters it with a weight ramped from 0 to 1 over the transfer time, while the monitor watches
//! it follow: the joint's torque stays `M v_i` through the transfer (bumpless), only its split
//! changes.

/// What one drive of a joint is, for the share.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Role {
    /// Follows its commands: carries `weight` (0 to 1; 1 once its transfer is over) of the share.
    InUse {
        /// Its weight in the share.
        weight: f32,
    },
    /// Flagged by its monitor: gets the probe, and delivers what its last report measured.
    Isolated {
        /// Its last Torque_Estimate, Nm (0 when it has not reported).
        delivers_nm: f32,
    },
    /// Out of control (errored, silent, idle, settling): gets zero and delivers none.
    Out,
}

/// Commands of one joint's drives (`out`, Nm, before each drive's limit) for the law's per-drive
/// command `v_nm`, with `probe_nm` to isolated drives. Returns false, with `out` untouched, when
/// no drive is in use (nothing can carry the share) or the share is not finite (estimates near
/// f32's range, as a spoofed report can carry): the caller sends the paper's command.
pub fn share<const M: usize>(
    v_nm: f32,
    roles: &[Role; M],
    probe_nm: f32,
    out: &mut [f32; M],
) -> bool {
    let mut carried = M as f32 * v_nm;
    let mut weights = 0.0f32;
    let mut in_use = 0usize;
    for r in roles {
        match *r {
            Role::InUse { weight } => {
                weights += weight;
                in_use += 1;
            }
            Role::Isolated { delivers_nm } => carried -= delivers_nm,
            Role::Out => {}
        }
    }
    if in_use == 0 {
        return false;
    }
    // Every drive in use entering at once (weights all 0): an equal split.
    let (per_weight, equal) = if weights > 1e-3 {
        (carried / weights, 0.0)
    } else {
        (0.0, carried / in_use as f32)
    };
    // Finite both (and the weights in [0, 1]): every share below is finite.
    if !(per_weight.is_finite() && equal.is_finite()) {
        return false;
    }
    for (o, r) in out.iter_mut().zip(roles) {
        *o = match *r {
            Role::InUse { weight } => weight * per_weight + equal,
            Role::Isolated { .. } => probe_nm,
            Role::Out => 0.0,
        };
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    const IN: Role = Role::InUse { weight: 1.0 };

    #[test]
    fn healthy_drives_share_the_command_as_the_paper_sends_it() {
        let mut out = [0.0; 2];
        assert!(share(4.0, &[IN, IN], 0.5, &mut out));
        assert_eq!(out, [4.0, 4.0]);
    }

    #[test]
    fn a_stuck_drive_is_compensated_by_what_it_is_measured_to_deliver() {
        let mut out = [0.0; 2];
        let stuck = Role::Isolated { delivers_nm: -5.0 };
        assert!(share(4.0, &[IN, stuck], 0.5, &mut out));
        // 8 Nm at the joint: 13 from the healthy drive, -5 from the stuck one.
        assert_eq!(out, [13.0, 0.5]);
        assert!(share(4.0, &[Role::Out, IN], 0.5, &mut out));
        assert_eq!(out, [0.0, 8.0]);
    }

    #[test]
    fn a_returning_drive_ramps_in_and_the_sum_stays() {
        let mut out = [0.0; 3];
        for w in [0.0f32, 0.25, 0.5, 1.0] {
            assert!(share(
                2.0,
                &[IN, Role::InUse { weight: w }, IN],
                0.5,
                &mut out
            ));
            assert!((out.iter().sum::<f32>() - 6.0).abs() < 1e-6, "{out:?}");
            assert!((out[1] - 6.0 * w / (2.0 + w)).abs() < 1e-6, "{out:?}");
        }
        let zero = Role::InUse { weight: 0.0 };
        assert!(share(2.0, &[zero, zero, Role::Out], 0.5, &mut out));
        assert_eq!(out, [3.0, 3.0, 0.0]);
    }

    #[test]
    fn a_share_beyond_f32_is_not_made() {
        let mut out = [7.0; 3];
        let huge = Role::Isolated {
            delivers_nm: -f32::MAX,
        };
        // 3 x 1e38 + 3.4e38 overflows: nothing shared, the caller's command stays.
        assert!(!share(
            1e38,
            &[IN, Role::InUse { weight: 0.0 }, huge],
            0.5,
            &mut out
        ));
        assert_eq!(out, [7.0; 3]);
        // Two entering drives (weights 0.001 in all) with a share near f32's range: inf per
        // weight, and 0 x inf would be NaN.
        let entering = Role::InUse { weight: 0.0011 };
        let zero = Role::InUse { weight: 0.0 };
        assert!(!share(1e35, &[entering, zero, huge], 0.5, &mut out));
        assert_eq!(out, [7.0; 3]);
    }

    #[test]
    fn with_no_drive_in_use_nothing_is_shared() {
        let mut out = [7.0; 2];
        let iso = Role::Isolated { delivers_nm: 1.0 };
        assert!(!share(4.0, &[iso, Role::Out], 0.5, &mut out));
        assert_eq!(out, [7.0, 7.0]);
    }
}
