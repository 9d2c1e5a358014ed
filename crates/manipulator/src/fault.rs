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

impl<T: crate::Real> FaultWindow<T> {
    /// Checks the window (`start_s >= 0`, `end_s > start_s`, both finite) and the kind's value
    /// (a finite stuck torque, an effectiveness in \[0, 1)).
    ///
    /// # Errors
    /// The first offending field.
    pub fn validate(&self) -> Result<(), crate::PlantError> {
        use crate::error::check;
        let zero = T::zero();
        check(
            "start_s",
            self.start_s.to_f64(),
            self.start_s >= zero,
            "must be >= 0",
        )?;
        if let Some(e) = self.end_s {
            check("end_s", e.to_f64(), e > self.start_s, "must be > start_s")?;
        }
        match self.kind {
            FaultKind::Stuck { torque_nm } => {
                check("torque_nm", torque_nm.to_f64(), true, "must be finite")
            }
            FaultKind::LossOfEffectiveness { effectiveness: k } => check(
                "effectiveness",
                k.to_f64(),
                k >= zero && k < T::one(),
                "must be in [0, 1)",
            ),
            FaultKind::StuckAtLast | FaultKind::Idle => Ok(()),
        }
    }
}

impl<T: PartialOrd + Copy> FaultWindow<T> {
    /// True when the fault is active at `t_s`.
    #[inline]
    pub fn active_at(&self, t_s: T) -> bool {
        t_s >= self.start_s && self.end_s.is_none_or(|e| t_s < e)
    }
}
