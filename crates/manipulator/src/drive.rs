//! One actuator of a joint: it saturates at its torque limit and, while a scheduled fault is
//! active, delivers what the fault model says instead of its command (\[14\]:
//! `tau_ij = (1 - sigma_ij) v_ij + sigma_ij tau_bar_ij`).

use heapless::Vec;

use crate::{FaultKind, FaultWindow, Real};

/// How many fault windows one drive can carry.
pub const MAX_FAULTS_PER_DRIVE: usize = 4;

/// A drive with its limit and fault schedule.
#[derive(Clone, Debug)]
pub struct Drive<T> {
    torque_limit_nm: T,
    faults: Vec<FaultWindow<T>, MAX_FAULTS_PER_DRIVE>,
    frozen_nm: Option<T>,
    last_nm: T,
}

impl<T: Real> Drive<T> {
    /// A healthy drive that saturates at +-`torque_limit_nm`. Returns None unless the limit is
    /// positive and finite.
    pub fn new(torque_limit_nm: T) -> Option<Self> {
        (torque_limit_nm > T::zero() && torque_limit_nm.is_finite()).then(|| Self {
            torque_limit_nm,
            faults: Vec::new(),
            frozen_nm: None,
            last_nm: T::zero(),
        })
    }

    /// The torque limit, Nm.
    pub fn torque_limit_nm(&self) -> T {
        self.torque_limit_nm
    }

    /// Schedules a fault.
    ///
    /// # Errors
    /// Gives the window back when [`MAX_FAULTS_PER_DRIVE`] are already scheduled.
    pub fn add_fault(&mut self, w: FaultWindow<T>) -> Result<(), FaultWindow<T>> {
        self.faults.push(w)
    }

    /// The first fault active at `t_s`, if any.
    pub fn active_fault(&self, t_s: T) -> Option<FaultKind<T>> {
        self.faults
            .iter()
            .find(|w| w.active_at(t_s))
            .map(|w| w.kind)
    }

    /// The torque this drive delivers over the period starting at `t_s` when commanded
    /// `command_nm`. A non-finite command is rejected (0 Nm), as a real drive rejects it.
    pub fn deliver(&mut self, t_s: T, command_nm: T) -> T {
        let lim = self.torque_limit_nm;
        let clamp = |x: T| x.max(-lim).min(lim);
        let cmd = if command_nm.is_finite() {
            clamp(command_nm)
        } else {
            T::zero()
        };
        let fault = self.active_fault(t_s);
        if !matches!(fault, Some(FaultKind::StuckAtLast)) {
            self.frozen_nm = None;
        }
        let out = match fault {
            None => cmd,
            Some(FaultKind::Stuck { torque_nm }) => clamp(torque_nm),
            Some(FaultKind::LossOfEffectiveness { effectiveness }) => effectiveness * cmd,
            Some(FaultKind::StuckAtLast) => *self.frozen_nm.get_or_insert(self.last_nm),
            Some(FaultKind::Idle) => T::zero(),
        };
        self.last_nm = out;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fault_kind_delivers_what_it_models() {
        let mut d = Drive::new(10.0).unwrap();
        d.add_fault(FaultWindow {
            kind: FaultKind::Stuck { torque_nm: -5.0 },
            start_s: 5.0,
            end_s: Some(10.0),
        })
        .unwrap();
        d.add_fault(FaultWindow {
            kind: FaultKind::LossOfEffectiveness { effectiveness: 0.4 },
            start_s: 10.0,
            end_s: Some(11.0),
        })
        .unwrap();
        d.add_fault(FaultWindow {
            kind: FaultKind::StuckAtLast,
            start_s: 12.0,
            end_s: Some(13.0),
        })
        .unwrap();
        d.add_fault(FaultWindow {
            kind: FaultKind::Idle,
            start_s: 14.0,
            end_s: None,
        })
        .unwrap();
        assert!(
            d.add_fault(FaultWindow {
                kind: FaultKind::Idle,
                start_s: 0.0,
                end_s: None
            })
            .is_err()
        );

        assert_eq!(d.deliver(0.0, 3.0), 3.0);
        assert_eq!(d.deliver(0.001, 30.0), 10.0, "saturates");
        assert_eq!(d.deliver(4.999, f64::NAN), 0.0, "rejects NaN");
        assert_eq!(d.deliver(5.0, 3.0), -5.0, "stuck from its onset");
        assert_eq!(d.deliver(9.999, 8.0), -5.0);
        assert_eq!(
            d.deliver(10.0, 5.0),
            2.0,
            "repaired at 10 s into 40 % effectiveness"
        );
        assert_eq!(d.deliver(11.5, 7.0), 7.0);
        assert_eq!(
            d.deliver(12.0, 1.0),
            7.0,
            "frozen at what it delivered before"
        );
        assert_eq!(d.deliver(12.5, -9.0), 7.0);
        assert_eq!(d.deliver(13.0, -9.0), -9.0);
        assert_eq!(d.deliver(14.0, 3.0), 0.0, "idle for good");
        assert_eq!(d.deliver(1e6, 3.0), 0.0);
        assert!(Drive::new(0.0).is_none());
    }
}
