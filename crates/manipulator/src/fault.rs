//! Drive fault models: what a failed drive delivers instead of its command.
//!
//! The paper's model is the stuck fault \[12\]-\[14\]: from t_ij on, drive j of joint i delivers an
//! unknown constant torque tau_bar_ij whatever it is commanded ("total loss of effectiveness",
//! TLOE). The others are what real drives also do.

/// How a faulty drive behaves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaultKind<T> {
    /// Delivers `torque_nm` whatever it is commanded (\[13\]-\[14\]; the paper's fault).
    Stuck {
        /// tau_bar, Nm (limited by the drive's torque limit).
        torque_nm: T,
    },
    /// Delivers `effectiveness * command` (partial loss of effectiveness), 0 <= k < 1.
    LossOfEffectiveness {
        /// k in [0, 1).
        effectiveness: T,
    },
    /// Freezes at the torque it was delivering when the fault began.
    StuckAtLast,
    /// Delivers 0 Nm (an axis that dropped to IDLE).
    Idle,
}

/// A fault active on `[start_s, end_s)`; `end_s = None` is permanent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaultWindow<T> {
    /// The behaviour while active.
    pub kind: FaultKind<T>,
    /// Onset, s.
    pub start_s: T,
    /// Repair, s (None: never).
    pub end_s: Option<T>,
}

impl<T: PartialOrd + Copy> FaultWindow<T> {
    /// True when the fault is active at `t_s`.
    #[inline]
    pub fn active_at(&self, t_s: T) -> bool {
        t_s >= self.start_s && self.end_s.is_none_or(|e| t_s < e)
    }
}
