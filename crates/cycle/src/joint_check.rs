//! Faults the drives' own estimates do not show: a joint-level trigger and a zero-sum excitation
//! that names the drive.
//!
//! A drive that fails after its current sensor (a broken winding, a slipping gear, a spoofed
//! report) tells [`crate::isolation`]'s monitor the torque it was asked for, and the paper's
//! compensation (\[15\]-\[16\]) absorbs the fault without naming it. Two steps find it, neither of
//! them needing an arm model (the controller stays model-free):
//!
//! 1. **Trigger**: joint i's tracking error |e_i| (the law's, \[22\]) passes `trigger_factor`
//!    times the largest it was over the last second before the current sixteenth (sixteen
//!    buckets of `bucket_periods`, the current one left out: an error that grows passes what it
//!    was a bucket before, never what it was a period before), and `trigger_floor_rad`. A fault the drives hide still shows as the error bump the adaptive
//!    laws need time to absorb. A trigger that was not a drive costs one test and nothing else.
//! 2. **Excitation**: drive a of the joint gets `+d s(t)` on top of its command, drive b `-d s(t)`,
//!    s = +-1 over eight halves of `half_periods` in the Thue-Morse order (+ - - + - + + -), 0
//!    in the first period of a half that changes sign (a missed command frame is then off by d,
//!    not 2d); d and the halves are the joint's own (a proximal joint carries the distal one's
//!    inertia, and under sensing noise needs a larger d than it: 12 Nm against 5 on the paper's
//!    arm under the soaks' 0.02 rad/s). A
//!    healthy pair cancels at the joint (its torque, and the tracking, do not change); a drive
//!    that does not deliver its part leaves the other's, and the joint accelerates with s. The
//!    joint's velocity over the test is fitted by least squares to a quartic in time (the arm's
//!    own motion; a cubic left enough of another joint's transient to reach 7 standard errors)
//!    plus the response to s: four lagged copies of s (the response's shape in the
//!    first periods after each sign change, whatever the loop and the arm make of it: a jump
//!    that the other joint's and this joint's feedback then shrink, a lag of the drives'
//!    current loops) and the integral of s (the acceleration that persists after them). The
//!    response is the velocity the fit gives four periods after a unit step of s, as a mean
//!    acceleration; beyond `min_response_rad_s2` and `t_crit` standard errors (from the fit's
//!    residuals, 39 degrees of freedom with 6 ms halves) it names the drive: a negative response
//!    (the joint missed a's part) is a, a positive one b. The sign needs only that a positive
//!    torque accelerates the joint positively in the first periods, before any feedback acts:
//!    true of every inertia matrix. The design (the regressors' normal matrix, inverted) depends
//!    only on the halves and the lag: it is built once, with the check, and a period adds its
//!    sample to eleven sums.
//!
//!    An earlier form fitted a line to each half and compared the eight slopes: where the
//!    feedback shrinks the jump within a few periods (joint 1 of the paper's arm, joint 2's loop
//!    holding it), the slopes follow the sign changes rather than the signs, their scatter about
//!    the model grew with the response itself, and a clear response stayed at 6 to 7 standard
//!    errors for seconds (the fit above puts the same tests at 40 to 80).
//!
//! One joint is tested at a time: the arm's coupling (the inverse inertia's off-diagonal) would
//! show one joint's net excitation in another's acceleration. A test that names nobody within
//! a factor 2 of `t_crit` (a close call) is repeated at once, ahead of the other joints' turns;
//! with `confirm_below_t`, so is one that names a drive below it, which the repeat must confirm
//! ([`Again`]). A repeat is not repeated. A test aborted because its joint's commands came
//! within d of a drive's limit waits for room, ahead of the other joints, for at most a test's
//! length and once in a row. A named drive is isolated like a flagged one
//! ([`crate::allocation`], delivering an unknown torque counted as 0) and tested again every
//! `retest_periods` with itself as a: `clear_tests` passes in a row (a response below a quarter
//! of the one that named it, and naming nobody) re-admit it (its own estimate cannot: it says
//! it follows).

use ctrl::Real;

use crate::isolation::{FailureKind, IsolationEvent};

/// Halves of one test.
pub const HALVES: usize = 8;
/// Thue-Morse signs of the halves: orthogonal to a constant, a ramp and a parabola in the half's
/// index, so the arm's acceleration and its first two derivatives leave the response.
const SIGNS: [f32; HALVES] = [1.0, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0];
/// Periods after a sign change over which the response takes any shape (lagged copies of s in
/// the fit); from then on it is taken as settled (the integral of s).
const SHAPE: usize = 4;
/// Terms of the polynomial in time for the arm's own motion.
const POLY: usize = 5;
/// Parameters of the fit: the polynomial, the shape, the settled part.
const PARAMS: usize = POLY + SHAPE + 1;
/// Entries of a symmetric PARAMS x PARAMS matrix's upper triangle.
const PACKED: usize = PARAMS * (PARAMS + 1) / 2;
/// An isolated drive's test passes within this many standard errors of no response.
const PASS_T: f32 = 3.0;
/// Buckets of the trigger's baseline.
const BUCKETS: usize = 16;
/// A test that names nobody but comes this close to `t_crit` (and is beyond
/// `min_response_rad_s2`) is a close call: its joint is tested again at once, ahead of the other
/// joints, once. A fault that starts during a test gives it only part of its response, and a
/// small one under noise can fall short of `t_crit` by chance; waiting for the other joints'
/// tests would add theirs to its time. Healthy tests come this close too (6 of the 8-hour
/// soak's 143,976, 166 of 144,083 on its lossy bus): each costs a test, and names nobody. Also
/// the level from which a repeat confirms a naming below `confirm_below_t`.
const CLOSE: f32 = 0.5;

/// The check's thresholds, in the cycle's periods; the excitation and its halves for each of the
/// J joints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointCheckConfig<const J: usize> {
    /// Trigger and test; false: neither (the drives' estimates alone).
    pub enabled: bool,
    /// The control period the counts below are of, s.
    pub period_s: f32,
    /// A test starts when |e| passes this times its recent largest ...
    pub trigger_factor: f32,
    /// ... and this, rad.
    pub trigger_floor_rad: f32,
    /// One bucket of the baseline, periods: the baseline spans sixteen.
    pub bucket_periods: u16,
    /// d of each joint, Nm: what each drive of the tested pair gets, + and -, on top of its
    /// command. Per joint: the response is d times the inverse inertia's diagonal, and a
    /// proximal joint carries the distal one's inertia (six times joint 2's on the paper's arm).
    pub excitation_nm: [f32; J],
    /// One half of each joint's excitation, periods.
    pub half_periods: [u16; J],
    /// Periods from a command to its effect in the velocity feedback (the drive's current loop,
    /// the encoder's latency).
    pub lag_periods: u16,
    /// The response names a drive beyond this many standard errors ...
    pub t_crit: f32,
    /// ... at once from this many on; between `t_crit` and this, if a second test, run at
    /// once, points at the same drive within a factor 2 of `t_crit` (0: always at once). A
    /// command frame a drive misses, or receives late, where the excitation steps leaves it a
    /// period or more on the old setpoint: one test on a bus that loses frames can show a
    /// response, two in a row are unlikely to.
    pub confirm_below_t: f32,
    /// ... and beyond this, rad/s^2.
    pub min_response_rad_s2: f32,
    /// After a test, periods before its joint can trigger again.
    pub holdoff_periods: u32,
    /// An isolated drive is tested again after this many periods.
    pub retest_periods: u32,
    /// Passed tests in a row that re-admit it (at least 1).
    pub clear_tests: u8,
    /// A joint untested this many periods is tested without a trigger (0: never): a fault the
    /// adaptive laws absorbed before its error bump could trigger is found all the same.
    pub self_test_periods: u32,
}

impl<const J: usize> JointCheckConfig<J> {
    /// Off. When on, for the paper's arm at 1 kHz: a test when |e| passes 1.5 times its largest
    /// of the second before the last 62 ms, and 2 mrad; 1 Nm in halves of 6 ms (a 49 ms test:
    /// the shorter the test, the less of the arm's own motion the fit leaves), the response
    /// read from 1 ms behind (the paper's sensing has no latency); a drive named beyond 10
    /// standard errors at once (the largest of 143,976 tests of healthy pairs under the 8-hour
    /// soak's noise was 5.5; on a bus losing 2 % of its frames, one of 144,083 reached 11.0,
    /// which `confirm_below_t` = 15 leaves to a repeat; a fault's response in the noiseless
    /// campaign is 40 to 80) and 0.1 rad/s^2; half a second between tests of a joint, a second
    /// between tests of an isolated drive, two passes to re-admit it; no self-test.
    pub const DEFAULT: Self = Self {
        enabled: false,
        period_s: 0.001,
        trigger_factor: 1.5,
        trigger_floor_rad: 0.002,
        bucket_periods: 62,
        excitation_nm: [1.0; J],
        half_periods: [6; J],
        lag_periods: 1,
        t_crit: 10.0,
        confirm_below_t: 0.0,
        min_response_rad_s2: 0.1,
        holdoff_periods: 500,
        retest_periods: 1000,
        clear_tests: 2,
        self_test_periods: 0,
    };

    /// Periods of one test of joint i (0-based): the eight halves and the lag.
    pub fn test_periods(&self, i: usize) -> u32 {
        self.half(i) * HALVES as u32 + u32::from(self.lag_periods)
    }

    /// Periods of one half of joint i's test: at least three (the fit then keeps 15 degrees of
    /// freedom).
    fn half(&self, i: usize) -> u32 {
        u32::from(self.half_periods.get(i).copied().unwrap_or(0).max(3))
    }

    /// Joint i's test geometry, what its fit's design depends on: the half's and the lag's
    /// periods.
    fn geometry(&self, i: usize) -> (u32, u32) {
        (self.half(i), u32::from(self.lag_periods))
    }
}

/// What a period changed in a joint's check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CheckEvent {
    /// A test started: `plus` gets +d s, `minus` -d s (0-based drives); `error_rad` is the error
    /// that triggered it (NaN for the test of an isolated drive).
    Started {
        /// Drive given +d s.
        plus: usize,
        /// Drive given -d s.
        minus: usize,
        /// |e| at the trigger, rad.
        error_rad: f32,
    },
    /// A test ended.
    Finished {
        /// The joint's response to the excitation, rad/s^2 (0 for a healthy pair).
        response_rad_s2: f32,
        /// Its standard errors.
        t: f32,
        /// The drive it names (0-based), if any.
        named: Option<usize>,
        /// Whether its joint is tested again at once, and why.
        again: Again,
    },
    /// A test ended early: one of its drives could not carry it on.
    Aborted {
        /// That drive (0-based).
        drive: usize,
        /// Why.
        why: AbortReason,
    },
}

/// Why a test's joint is tested again at once, ahead of the other joints (a repeat is not
/// repeated).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Again {
    /// It is not: the joints take their turns.
    No,
    /// The test named nobody, within a factor 2 of `t_crit`.
    Close,
    /// It points at this drive (0-based) beyond `t_crit` but below `confirm_below_t`: the
    /// drive is named if the repeat points at it too, within a factor 2 of `t_crit`.
    Confirm(usize),
}

/// Why a drive cannot take part in a test (or carry one on).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AbortReason {
    /// It is out of control: an error, a lost heartbeat, a stop, not yet re-admitted.
    LeftControl,
    /// Its torque monitor (or the check) flagged it.
    Flagged,
    /// Its command leaves no room for the excitation under its torque limit (a clamped part
    /// would not cancel).
    NoRoom,
}

impl core::fmt::Display for AbortReason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::LeftControl => "left control",
            Self::Flagged => "was flagged",
            Self::NoRoom => "has no room for the excitation under its torque limit",
        })
    }
}

impl core::fmt::Display for CheckEvent {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use crate::isolation::write_fixed;
        match *self {
            Self::Started {
                plus,
                minus,
                error_rad,
            } => {
                write!(f, "excites drive {} + and drive {} -", plus + 1, minus + 1)?;
                if error_rad.is_nan() {
                    f.write_str(" (an isolated drive's test)")
                } else {
                    f.write_str(" (|e| ")?;
                    write_fixed(f, error_rad * 1000.0, 100)?;
                    f.write_str(" mrad)")
                }
            }
            Self::Finished {
                response_rad_s2,
                t,
                named,
                again,
            } => {
                f.write_str("response ")?;
                write_fixed(f, response_rad_s2, 100)?;
                f.write_str(" rad/s^2, ")?;
                write_fixed(f, t, 10)?;
                f.write_str(" standard errors: ")?;
                match named {
                    Some(j) => write!(f, "drive {} misses its part", j + 1),
                    None => match again {
                        Again::No => f.write_str("names no drive"),
                        Again::Close => f.write_str("names no drive, close: tested again"),
                        Again::Confirm(j) => write!(
                            f,
                            "drive {} misses its part, to be confirmed: tested again",
                            j + 1
                        ),
                    },
                }
            }
            Self::Aborted { drive, why } => write!(f, "aborted: drive {} {why}", drive + 1),
        }
    }
}

/// What the tested pair gets on top of its commands in one period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Excitation {
    /// The joint under test (0-based).
    pub joint: usize,
    /// The drive that gets `+nm` ...
    pub plus: usize,
    /// ... and the one that gets `-nm` (0-based).
    pub minus: usize,
    /// d s(t), Nm.
    pub nm: f32,
}

/// A drive the check isolated.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Hidden {
    response_rad_s2: f32,
    /// The period of its next test.
    retest_at: u64,
    passes: u8,
}

/// The test under way.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Test {
    joint: usize,
    plus: usize,
    minus: usize,
    /// An isolated drive's test.
    retest: bool,
    /// Why it runs, if it repeats the test before (a repeat is not repeated).
    again: Again,
    /// It started when its joint had room again, after a test that lost it (one wait in a
    /// row).
    waited: bool,
    /// Periods since it started.
    k: u32,
    /// The test's first velocity and its change from the period before: the samples are taken
    /// relative to the line they make (the fit has a line of its own, so this changes nothing
    /// but the sums' range: f32 keeps the residuals' digits when the arm's motion is large).
    v0: f32,
    slope0: f32,
    /// The excitation's recent signs and its integral (the shape's and the settled part's
    /// regressors).
    signs: Signs,
    /// The regressors times the samples, summed ...
    xy: [f32; PARAMS],
    /// ... and the samples' squares.
    yy: f32,
}

/// The fit's design for one test geometry: the inverse of the regressors' normal matrix, and
/// what the response and its variance take of it. It depends only on the halves and the lag,
/// so it is built with the check, away from the control period.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Design {
    /// The geometry it is for: the halves' and the lag's periods.
    half: u32,
    lag: u32,
    /// Samples, and 2 / (samples - 1): time on [-1, 1] for the polynomial.
    n: u32,
    x_scale: f32,
    /// (X'X)^-1, its upper triangle by rows, the off-diagonal terms doubled: the quadratic
    /// form b' (X'X)^-1 b in 55 multiply-adds instead of 100 (the test's last period has
    /// room for no more on the MCU).
    inv: [f32; PACKED],
    /// The response (the shape's coefficients summed) is `gain . X'y` ...
    gain: [f32; PARAMS],
    /// ... and its variance `var_factor` sigma^2.
    var_factor: f32,
}

impl Design {
    /// The design for halves of `half` periods and a lag of `lag` (none if the normal matrix is
    /// singular, which no geometry the check accepts makes).
    fn new((half, lag): (u32, u32)) -> Self {
        let n = half * HALVES as u32 + lag;
        let x_scale = 2.0 / (n.max(2) - 1) as f32;
        let mut d = Self {
            half,
            lag,
            n,
            x_scale,
            inv: [0.0; PACKED],
            gain: [0.0; PARAMS],
            var_factor: 0.0,
        };
        // The normal matrix in f64 (a once-only cost; f32 would lose the lagged copies'
        // differences, which are what the shape's coefficients rest on), then Gauss-Jordan with
        // partial pivoting.
        let mut a = [[0.0f64; 2 * PARAMS]; PARAMS];
        let mut signs = Signs::default();
        for k in 0..n {
            let r = d.regressors(k, &mut signs);
            for (i, row) in a.iter_mut().enumerate() {
                for j in 0..PARAMS {
                    row[j] += f64::from(r[i]) * f64::from(r[j]);
                }
            }
        }
        for (i, row) in a.iter_mut().enumerate() {
            row[PARAMS + i] = 1.0;
        }
        for col in 0..PARAMS {
            let mut pivot = col;
            for r in col + 1..PARAMS {
                if a[r][col].abs() > a[pivot][col].abs() {
                    pivot = r;
                }
            }
            a.swap(col, pivot);
            let p = a[col][col];
            if p.abs() < 1e-12 {
                return d;
            }
            for x in a[col].iter_mut() {
                *x /= p;
            }
            let pivot_row = a[col];
            for (r, row) in a.iter_mut().enumerate() {
                if r != col {
                    let f = row[col];
                    for (x, pr) in row.iter_mut().zip(pivot_row) {
                        *x -= f * pr;
                    }
                }
            }
        }
        // The response: the shape's coefficients summed, the velocity the fit gives SHAPE
        // periods into a unit step. (Adding the settled part's for the rest of a half, the
        // velocity a half into the step, named more on joint 1 under noise with long halves and
        // fewer elsewhere: the noisy campaign's 18 cells split, so the simpler stays.)
        let weight = |j: usize| {
            if (POLY..POLY + SHAPE).contains(&j) {
                1.0
            } else {
                0.0
            }
        };
        let mut var = 0.0f64;
        let mut at = 0;
        for i in 0..PARAMS {
            let mut g = 0.0f64;
            for j in 0..PARAMS {
                if j >= i {
                    let twice = if j > i { 2.0 } else { 1.0 };
                    d.inv[at] = (twice * a[i][PARAMS + j]) as f32;
                    at += 1;
                }
                g += weight(j) * a[i][PARAMS + j];
            }
            d.gain[i] = g as f32;
            var += weight(i) * g;
        }
        d.var_factor = var as f32;
        d
    }

    /// s in the test's period m (0 after the eight halves): the half's sign, but 0 in the first
    /// period of a half whose sign differs from the one before. A command frame a drive misses
    /// leaves it at its last setpoint for a period; across a sign change from +d to -d that is a
    /// one-period impulse of 2d at the joint, which a healthy pair's test would take for a
    /// response (on a bus losing 2 % of its frames, 9.4 standard errors in 144,000 tests of a
    /// 5 Nm excitation on the paper's joint 2). Through 0 a missed frame is off by d.
    #[inline(always)]
    fn sign(&self, m: u32) -> f32 {
        let i = m / self.half;
        let Some(&s) = SIGNS.get(i as usize) else {
            return 0.0;
        };
        if m == i * self.half && i > 0 && SIGNS[i as usize - 1] != s {
            0.0
        } else {
            s
        }
    }

    /// Sample k's regressors: 1, x .. x^4 (x: time on [-1, 1]), s of the periods `lag` to
    /// `lag + SHAPE - 1` before (0 outside the test), and the integral of s up to `lag + SHAPE`
    /// periods before, which `signs` carries from sample to sample (one sign looked up a
    /// period, the others shifted along).
    #[inline(always)]
    fn regressors(&self, k: u32, signs: &mut Signs) -> [f32; PARAMS] {
        let recent = &mut signs.recent;
        recent.copy_within(0..SHAPE, 1);
        recent[0] = match k.checked_sub(self.lag) {
            Some(m) => self.sign(m),
            _ => 0.0,
        };
        signs.integral += recent[SHAPE];
        let x = k as f32 * self.x_scale - 1.0;
        let mut r = [0.0; PARAMS];
        let mut p = 1.0;
        for slot in &mut r[..POLY] {
            *slot = p;
            p *= x;
        }
        r[POLY..POLY + SHAPE].copy_from_slice(&recent[..SHAPE]);
        r[PARAMS - 1] = signs.integral;
        r
    }
}

/// The excitation's signs of the last SHAPE + 1 samples' lags, newest first, and the integral of
/// the older ones.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Signs {
    recent: [f32; SHAPE + 1],
    integral: f32,
}

/// The check of every joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointChecks<const J: usize, const M: usize> {
    /// Largest |e| of each bucket, the current one at `at`.
    peak_rad: [[f32; BUCKETS]; J],
    /// The largest of the buckets before the current one.
    base_rad: [f32; J],
    /// The next bucket's baseline, folded a bucket a period (the largest of the buckets that
    /// stay in it; the current one joins at the change): no period folds all sixteen.
    next_base_rad: [f32; J],
    at: usize,
    in_bucket: u16,
    /// Every bucket has been filled once: before, no baseline (the start-up's transient).
    warm: bool,
    /// Periods run (the check's clock: every deadline below is a period of it).
    now: u64,
    /// Joint i may trigger again from this period.
    holdoff_until: [u64; J],
    /// Joint i is tested without a trigger from this period ([`JointCheckConfig::self_test_periods`]
    /// after its last test started, or after the check started): a deadline, one compare a
    /// period.
    self_test_at: [u64; J],
    /// A joint triggered, waiting for the test in progress on another.
    pending: [bool; J],
    /// The joint tested last.
    last_joint: usize,
    /// The joint tested next, ahead of the others, why (a repeat, or `Again::No`: its test
    /// lost its room under the torque limit), and the period up to which it waits for a usable
    /// pair (its joint's commands near a drive's limit: a fault close to what the partner can
    /// carry).
    first: Option<(usize, Again, u64)>,
    test: Option<Test>,
    isolated: [[Option<Hidden>; M]; J],
    /// The fit's design for each joint's test geometry.
    designs: [Design; J],
    /// Each joint's velocity of the period before (a test's first samples' line).
    last_v_rad_s: [f32; J],
}

impl<const J: usize, const M: usize> Default for JointChecks<J, M> {
    fn default() -> Self {
        Self::new(&JointCheckConfig::<J>::DEFAULT)
    }
}

impl<const J: usize, const M: usize> JointChecks<J, M> {
    /// No baseline, nothing isolated; `cfg` schedules the first self-tests and sets the fit's
    /// designs (some 5,000 multiply-adds in f64 a joint with 6 ms halves: build the check at
    /// start-up, not in a period).
    pub fn new(cfg: &JointCheckConfig<J>) -> Self {
        Self {
            peak_rad: [[0.0; BUCKETS]; J],
            base_rad: [0.0; J],
            next_base_rad: [0.0; J],
            at: 0,
            in_bucket: 0,
            warm: false,
            now: 0,
            holdoff_until: [0; J],
            self_test_at: [cfg.self_test_periods as u64; J],
            pending: [false; J],
            last_joint: J.saturating_sub(1),
            first: None,
            test: None,
            isolated: [[None; M]; J],
            designs: core::array::from_fn(|i| Design::new(cfg.geometry(i))),
            last_v_rad_s: [0.0; J],
        }
    }

    /// What drive j of joint i looks like, if the check isolated it.
    pub fn flagged(&self, i: usize, j: usize) -> Option<FailureKind> {
        let h = self.isolated.get(i)?.get(j)?.as_ref()?;
        Some(FailureKind::Hidden {
            response_rad_s2: h.response_rad_s2,
        })
    }

    /// Forgets that the check isolated drive j of joint i: its monitor has flagged it, and its
    /// own reports (which show the failure after all) govern its re-admission from now on.
    pub fn forget(&mut self, i: usize, j: usize) {
        if let Some(slot) = self.isolated.get_mut(i).and_then(|r| r.get_mut(j)) {
            *slot = None;
        }
    }

    /// One period of a running cycle: the law's errors `error_rad` and the velocities it got
    /// `qd_rad_s`; `usable(i, j)`: `Ok` if drive j of joint i is in control, its monitor has not flagged
    /// it, and its command leaves room for the excitation (asked only when a test needs it).
    /// Returns what the tested pair gets on top of its commands this period; writes the tests'
    /// events to `checks` and the drives' isolation to `isolation`.
    pub fn period(
        &mut self,
        cfg: &JointCheckConfig<J>,
        error_rad: &[f32; J],
        qd_rad_s: &[f32; J],
        usable: &impl Fn(usize, usize) -> Result<(), AbortReason>,
        checks: &mut [Option<CheckEvent>; J],
        isolation: &mut [[Option<IsolationEvent>; M]; J],
    ) -> Option<Excitation> {
        if !cfg.enabled {
            return None;
        }
        // Wrapping: 64 bits of periods last 580 million years at 1 kHz, and saturating costs
        // a compare on the MCU.
        self.now = self.now.wrapping_add(1);
        let before_rad_s = core::mem::replace(&mut self.last_v_rad_s, *qd_rad_s);
        self.trigger(cfg, error_rad);
        if self.test.is_none() {
            self.start(cfg, error_rad, usable, checks);
        }
        let mut exc = None;
        // In place: the test is 60 bytes, a copy in and out each period a memcpy on the MCU.
        let Some(t) = self.test.as_mut() else {
            return exc;
        };
        // Its drives must stay in control and unflagged by their monitors throughout (a drive
        // under its test again is the check's own isolated one).
        let stop = if let Err(why) = usable(t.joint, t.plus) {
            Some((t.plus, why))
        } else if let Err(why) = usable(t.joint, t.minus) {
            Some((t.minus, why))
        } else if self.isolated[t.joint][t.minus].is_some() {
            Some((t.minus, AbortReason::Flagged))
        } else {
            None
        };
        if let Some((drive, why)) = stop {
            // A first test only: a repeat is not repeated, nor is a wait.
            let first_test = !t.retest && !t.waited && t.again == Again::No;
            let (joint, wait) = (t.joint, why == AbortReason::NoRoom && first_test);
            self.test = None;
            self.holdoff_until[joint] = self.now.saturating_add(cfg.holdoff_periods.into());
            // Its joint's commands came within d of a drive's limit: it waits for room, at most
            // a test's length, rather than for the other joints' tests and its next turn (in
            // the noiseless campaign a 20 Nm stuck drive of joint 1 was named 240 ms after its
            // start instead of 181).
            if wait {
                self.first = Some((joint, Again::No, self.wait_until(joint)));
            }
            checks[joint] = Some(CheckEvent::Aborted { drive, why });
            return None;
        }
        let design = &self.designs[t.joint];
        let h = design.half;
        if t.k < HALVES as u32 * h {
            exc = Some(Excitation {
                joint: t.joint,
                plus: t.plus,
                minus: t.minus,
                nm: cfg.excitation_nm[t.joint] * design.sign(t.k),
            });
        }
        let v = qd_rad_s[t.joint];
        // A non-finite velocity is no sample: the law has stopped the cycle on it before.
        let v = if v.is_finite() { v } else { t.v0 };
        if t.k == 0 {
            t.v0 = v;
            let step = v - before_rad_s[t.joint];
            t.slope0 = if step.is_finite() { step } else { 0.0 };
        }
        let y = v - t.v0 - t.k as f32 * t.slope0;
        let r = design.regressors(t.k, &mut t.signs);
        for (s, x) in t.xy.iter_mut().zip(r) {
            *s += x * y;
        }
        t.yy += y * y;
        let done = t.k + 1 >= design.n;
        t.k += 1;
        if done {
            let t = *t;
            self.test = None;
            self.finish(cfg, &t, checks, isolation);
        }
        exc
    }

    /// The baseline's buckets, and the joints whose error passes it.
    fn trigger(&mut self, cfg: &JointCheckConfig<J>, error_rad: &[f32; J]) {
        let tested = self.test.as_ref().map(|t| t.joint);
        let at = self.at;
        for i in 0..J {
            if self.now >= self.self_test_at[i] && cfg.self_test_periods > 0 && self.warm {
                self.pending[i] = true;
            }
            let e = error_rad[i].abs();
            // The error's thresholds first: they fail in almost every period. A NaN fails them
            // all; an infinite error is no peak (the law stops the cycle on it).
            if e > cfg.trigger_floor_rad
                && e > cfg.trigger_factor * self.base_rad[i]
                && e.is_finite()
                && self.warm
                && self.now >= self.holdoff_until[i]
                && tested != Some(i)
            {
                self.pending[i] = true;
            }
            let peak = &mut self.peak_rad[i][at];
            if e > *peak && e.is_finite() {
                *peak = e;
            }
        }
        // The next baseline is every bucket but the one the change clears (the oldest, after
        // the current) and the current one, fourteen complete buckets: one a period.
        let k = usize::from(self.in_bucket);
        if k < BUCKETS - 2 {
            self.fold_next(k);
        }
        self.in_bucket = self.in_bucket.saturating_add(1);
        if self.in_bucket >= cfg.bucket_periods.max(1) {
            // A bucket shorter than fourteen periods folds the rest at its end.
            for k in usize::from(self.in_bucket)..BUCKETS - 2 {
                self.fold_next(k);
            }
            self.in_bucket = 0;
            let done = self.at;
            self.at = (self.at + 1) % BUCKETS;
            self.warm |= self.at == 0;
            for ((p, b), next) in self
                .peak_rad
                .iter_mut()
                .zip(&mut self.base_rad)
                .zip(&mut self.next_base_rad)
            {
                *b = next.max_cmp(p[done]);
                *next = 0.0;
                p[self.at] = 0.0;
            }
        }
    }

    /// The last period joint i waits for room to be tested ahead of the others: a test's length
    /// from now.
    fn wait_until(&self, i: usize) -> u64 {
        self.now.saturating_add(self.designs[i].n.into())
    }

    /// Folds the k-th of the fourteen complete buckets that stay in the next baseline into it.
    fn fold_next(&mut self, k: usize) {
        let n = (self.at + 2 + k) % BUCKETS;
        for (p, m) in self.peak_rad.iter().zip(&mut self.next_base_rad) {
            *m = m.max_cmp(p[n]);
        }
    }

    /// Starts the next test: a triggered joint's first two healthy drives (usable, not isolated
    /// by the check), else an isolated drive in control due for its test, against its joint's
    /// first healthy one.
    fn start(
        &mut self,
        cfg: &JointCheckConfig<J>,
        error_rad: &[f32; J],
        usable: &impl Fn(usize, usize) -> Result<(), AbortReason>,
        checks: &mut [Option<CheckEvent>; J],
    ) {
        let healthy = |i: usize, j: usize| self.isolated[i][j].is_none() && usable(i, j).is_ok();
        let pair = |i: usize| {
            let mut it = (0..M).filter(|&j| healthy(i, j));
            it.next().zip(it.next())
        };
        // A repeat's joint, or one waiting for room, first, whatever else is pending; it waits
        // for a usable pair (room) a test's length at most.
        let mut next = None;
        let mut waited = false;
        if let Some((i, why, until)) = self.first {
            next = pair(i).map(|(a, b)| (i, a, b, false, why));
            if next.is_none() && self.now < until {
                return;
            }
            (self.first, waited) = (None, next.is_some() && why == Again::No);
        }
        // Round robin from the joint after the last one tested: with a test longer than the
        // self-test interval, the first joint would be due again at every start and the others
        // never tested (seen with 24 ms halves and a 0.1 s self-test).
        for n in 0..J {
            if next.is_some() {
                break;
            }
            let i = (self.last_joint + 1 + n) % J;
            if !self.pending[i] {
                continue;
            }
            next = pair(i).map(|(a, b)| (i, a, b, false, Again::No));
        }
        if let Some((i, ..)) = next {
            self.pending[i] = false;
        } else {
            // A triggered joint without a healthy pair waits no longer.
            self.pending = [false; J];
            'due: for i in 0..J {
                for j in 0..M {
                    if self.isolated[i][j].is_some_and(|h| self.now >= h.retest_at)
                        && usable(i, j).is_ok()
                        && let Some(b) = (0..M).find(|&b| healthy(i, b))
                    {
                        next = Some((i, j, b, true, Again::No));
                        break 'due;
                    }
                }
            }
        }
        let Some((joint, plus, minus, retest, again)) = next else {
            return;
        };
        // A configuration other than the one the check was built with (never on the MCU, whose
        // configuration is fixed): its design, once.
        let geometry = cfg.geometry(joint);
        let design = &mut self.designs[joint];
        if (design.half, design.lag) != geometry {
            *design = Design::new(geometry);
        }
        // A test that waited for room keeps the self-test schedule of the one that lost it: where
        // the room comes and goes (a large d under noise), it is often lost again at once, and
        // the joint's next turn must not move with it.
        if !waited {
            self.self_test_at[joint] = self.now.saturating_add(u64::from(cfg.self_test_periods));
        }
        self.last_joint = joint;
        self.test = Some(Test {
            joint,
            plus,
            minus,
            retest,
            again,
            waited,
            k: 0,
            v0: 0.0,
            slope0: 0.0,
            signs: Signs::default(),
            xy: [0.0; PARAMS],
            yy: 0.0,
        });
        checks[joint] = Some(CheckEvent::Started {
            plus,
            minus,
            error_rad: if retest {
                f32::NAN
            } else {
                error_rad[joint].abs()
            },
        });
    }

    /// The test's verdict, and what it changes.
    fn finish(
        &mut self,
        cfg: &JointCheckConfig<J>,
        t: &Test,
        checks: &mut [Option<CheckEvent>; J],
        isolation: &mut [[Option<IsolationEvent>; M]; J],
    ) {
        // The response is gain . X'y; the residuals' sum of squares y'y - c . X'y with
        // c = (X'X)^-1 X'y (floored below).
        let d = &self.designs[t.joint];
        let mut mean = 0.0f32;
        let mut fitted = 0.0f32;
        let mut at = 0;
        // Constant trip counts: unrolled, every index a constant.
        for i in 0..PARAMS {
            let mut c = 0.0f32;
            for j in i..PARAMS {
                c += d.inv[at] * t.xy[j];
                at += 1;
            }
            fitted += c * t.xy[i];
            mean += d.gain[i] * t.xy[i];
        }
        let dof = d.n.saturating_sub(PARAMS as u32).max(1) as f32;
        // No less than the sums' own rounding (n terms of f32): a fit cannot resolve residuals
        // below it, and rounding must not pass for a perfect fit.
        let floor = d.n as f32 * f32::EPSILON * t.yy;
        let rss = (t.yy - fitted).max_cmp(floor);
        let var = if rss > 0.0 {
            rss / dof * d.var_factor
        } else {
            0.0
        };
        let se = if var > 0.0 { var.root() } else { 0.0 };
        let tstat = if se > 0.0 {
            mean / se
        } else if mean == 0.0 {
            0.0
        } else {
            mean * f32::INFINITY
        };
        // The velocity SHAPE periods into a unit step, as their mean acceleration.
        let response_rad_s2 = mean / (SHAPE as f32 * cfg.period_s);
        let points = if mean < 0.0 { t.plus } else { t.minus };
        let (size, level) = (response_rad_s2.abs(), tstat.abs());
        let big = size >= cfg.min_response_rad_s2;
        let repeat = t.again != Again::No;
        // A repeat, or an isolated drive's test, judges alone beyond t_crit; a first test only
        // from `confirm_below_t` on. A repeat that points at the drive its first test pointed
        // at confirms it from half of t_crit on.
        let confirms = t.again == Again::Confirm(points) && level >= CLOSE * cfg.t_crit;
        let alone = level >= cfg.t_crit && (repeat || t.retest || level >= cfg.confirm_below_t);
        let named = (big && (alone || confirms)).then_some(points);
        let again = if named.is_some() || repeat || t.retest || !big {
            Again::No
        } else if level >= cfg.t_crit {
            Again::Confirm(points)
        } else if level >= CLOSE * cfg.t_crit {
            Again::Close
        } else {
            Again::No
        };
        if again != Again::No {
            self.first = Some((t.joint, again, self.wait_until(t.joint)));
        }
        checks[t.joint] = Some(CheckEvent::Finished {
            response_rad_s2,
            t: tstat,
            named,
            again,
        });
        self.holdoff_until[t.joint] = self.now.saturating_add(cfg.holdoff_periods.into());
        let retest_at = self.now.saturating_add(cfg.retest_periods.into());
        let isolate = |slot: &mut Option<Hidden>, ev: &mut Option<IsolationEvent>| {
            let h = Hidden {
                response_rad_s2,
                retest_at,
                passes: 0,
            };
            *slot = Some(h);
            *ev = Some(IsolationEvent::Flagged(FailureKind::Hidden {
                response_rad_s2,
            }));
        };
        if !t.retest {
            if let Some(j) = named {
                isolate(&mut self.isolated[t.joint][j], &mut isolation[t.joint][j]);
            }
            return;
        }
        // An isolated drive's test judges that drive only: its partner carries the joint, and a
        // response against it is the pair's difference, not a verdict on the partner (a stuck
        // drive's test once named its healthy partner so, leaving the joint no drive).
        let Some(h) = &mut self.isolated[t.joint][t.plus] else {
            return;
        };
        h.retest_at = retest_at;
        // A pass is evidence of health, not only the lack of evidence of a failure: the response
        // below a quarter of the one that named the drive, and within PASS_T standard errors of
        // none or below the smallest response that names (a stuck drive's response that merely
        // missed t_crit, or one the loop's gain has shrunk but not its sign, is no pass; a
        // noiseless fit's tiny residuals make a healthy drive's tiny response many standard
        // errors, and that is a pass).
        let pass = size < 0.25 * h.response_rad_s2.abs() && (level < PASS_T || !big);
        if !pass {
            h.passes = 0;
            if named == Some(t.plus) {
                h.response_rad_s2 = response_rad_s2;
            }
            return;
        }
        h.passes = h.passes.saturating_add(1);
        if h.passes >= cfg.clear_tests.max(1) {
            self.isolated[t.joint][t.plus] = None;
            isolation[t.joint][t.plus] = Some(IsolationEvent::Cleared);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f32 = 0.001;

    /// The excitation as each drive's part, Nm.
    fn parts<const J: usize>(x: Option<Excitation>) -> [[f32; 2]; J] {
        let mut a = [[0.0; 2]; J];
        if let Some(x) = x {
            a[x.joint][x.plus] += x.nm;
            a[x.joint][x.minus] -= x.nm;
        }
        a
    }

    /// A step of xorshift32 on `x`: uniform on [-0.5, 0.5].
    fn xorshift(x: &mut u32) -> f32 {
        *x ^= *x << 13;
        *x ^= *x >> 17;
        *x ^= *x << 5;
        *x as f32 / u32::MAX as f32 - 0.5
    }

    fn cfg<const J: usize>() -> JointCheckConfig<J> {
        JointCheckConfig {
            enabled: true,
            ..JointCheckConfig::DEFAULT
        }
    }

    /// A one-joint, two-drive arm of inverse inertia `g` (1/(kg m^2)) under a smooth
    /// acceleration `arm(t)`, where drive j delivers `gain[j]` of its excitation (the commands
    /// themselves are the arm's), with the response `lag` periods late and velocity noise from
    /// `noise(k)`; runs `periods` of the check with `error(t)` as the law's error. Returns every
    /// event with its period.
    #[allow(clippy::type_complexity)]
    fn run(
        c: &JointCheckConfig<1>,
        g: f32,
        gain: [f32; 2],
        arm: impl Fn(f32) -> f32,
        error: impl Fn(f32) -> f32,
        noise: impl Fn(u32) -> f32,
        periods: u32,
    ) -> (
        Vec<(u32, CheckEvent)>,
        Vec<(u32, usize, IsolationEvent)>,
        f32,
    ) {
        let mut ch = JointChecks::<1, 2>::new(c);
        let mut v = 0.0f32;
        let mut pending = [0.0f32; 4];
        let (mut checks, mut isos) = (Vec::new(), Vec::new());
        let mut max_exc = 0.0f32;
        for k in 0..periods {
            let t = k as f32 * DT;
            let mut ev = [None];
            let mut iso = [[None; 2]];
            let exc = parts::<1>(ch.period(
                c,
                &[error(t)],
                &[v + noise(k)],
                &|_, _| Ok(()),
                &mut ev,
                &mut iso,
            ));
            let net = gain[0] * exc[0][0] + gain[1] * exc[0][1];
            max_exc = max_exc.max(exc[0][0].abs());
            // The net excitation reaches the velocity `lag` periods later.
            pending.rotate_left(1);
            pending[3] = net;
            v += (arm(t) + g * pending[4 - c.lag_periods as usize]) * DT;
            if let Some(e) = ev[0] {
                checks.push((k, e));
            }
            for (j, e) in iso[0].iter().enumerate() {
                if let Some(e) = e {
                    isos.push((k, j, *e));
                }
            }
        }
        (checks, isos, max_exc)
    }

    /// The baseline folded a bucket a period is, in every period, the largest of every bucket
    /// but the current one, whatever the bucket's length.
    #[test]
    fn the_baseline_folded_a_bucket_a_period_is_the_largest_of_the_others() {
        for bucket_periods in [1u16, 2, 13, 14, 15, 62] {
            let c = JointCheckConfig {
                bucket_periods,
                ..cfg()
            };
            let mut ch = JointChecks::<2, 2>::new(&c);
            let mut x = 12345u32;
            let mut e = || {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (x >> 8) as f32 / (1u32 << 24) as f32 * 0.01
            };
            for k in 0..40 * u32::from(bucket_periods) {
                // Joint 2's error is joint 1's halved: each joint has a baseline of its own.
                let a = e();
                ch.trigger(&c, &[a, 0.5 * a]);
                for i in 0..2 {
                    let others = (0..BUCKETS)
                        .filter(|&b| b != ch.at)
                        .map(|b| ch.peak_rad[i][b])
                        .fold(0.0f32, f32::max);
                    assert_eq!(
                        ch.base_rad[i], others,
                        "bucket {bucket_periods}, period {k}"
                    );
                }
            }
            assert!(ch.warm && ch.base_rad[0] > 0.0);
        }
    }

    /// |e| steady at 1 mrad, a step to 5 mrad at 1.5 s.
    fn bump(t: f32) -> f32 {
        if t < 1.5 { 0.001 } else { 0.005 }
    }

    fn arm(t: f32) -> f32 {
        // The paper's reference is slow; its acceleration and its derivatives are what the
        // Thue-Morse order must cancel, here with a fault's ramp on top.
        3.0 * (2.0 * t).sin() + 40.0 * (t - 1.5).max(0.0)
    }

    #[test]
    fn a_drive_that_does_not_deliver_its_part_is_named_by_the_sign_of_the_response() {
        let c = cfg();
        for (gain, culprit) in [([0.0, 1.0], 0), ([1.0, 0.0], 1), ([1.0, 0.5], 1)] {
            let (checks, isos, max_exc) = run(&c, 0.7, gain, arm, bump, |_| 0.0, 2000);
            let started = checks
                .iter()
                .find(|(_, e)| matches!(e, CheckEvent::Started { .. }))
                .expect("the bump triggers a test");
            assert_eq!(started.0, 1500, "triggered in the bump's first period");
            assert!(!isos.is_empty(), "{gain:?}: {checks:?}");
            let (k, j, e) = isos[0];
            assert_eq!(j, culprit, "{gain:?}: {checks:?}");
            assert!(matches!(
                e,
                IsolationEvent::Flagged(FailureKind::Hidden { .. })
            ));
            assert_eq!(k, 1500 + c.test_periods(0) - 1, "named when the test ends");
            assert!(max_exc <= c.excitation_nm[0]);
            let CheckEvent::Finished {
                response_rad_s2, ..
            } = checks[1].1
            else {
                panic!("{checks:?}")
            };
            // The joint's response: g times the part the weak drive did not deliver.
            let expect = 0.7 * (gain[0] - gain[1]) * c.excitation_nm[0];
            assert!(
                (response_rad_s2 - expect).abs() < 0.1 * expect.abs(),
                "{response_rad_s2} against {expect}"
            );
        }
    }

    #[test]
    fn a_healthy_pair_is_named_by_no_test_under_the_arms_own_motion_and_noise() {
        let c = cfg();
        // Noise of the soak's size (0.02 rad/s per report, uniform), from xorshift32 seeded by
        // the period (a multiplicative hash of the period alone, used before, is a lattice: its
        // consecutive values are anything but independent).
        let noise = |k: u32| {
            let mut x = k.wrapping_mul(2_654_435_761) | 1;
            for _ in 0..3 {
                xorshift(&mut x);
            }
            0.04 * xorshift(&mut x) * 1.7
        };
        // A bump every 1.1 s (the baseline spans 1 s): many tests.
        let e = |t: f32| 0.001 + 0.01 * ((t / 1.1).fract() > 0.95) as u8 as f32;
        let (checks, isos, _) = run(&c, 0.7, [1.0, 1.0], arm, e, noise, 60_000);
        let finished = checks
            .iter()
            .filter(|(_, e)| matches!(e, CheckEvent::Finished { .. }))
            .count();
        assert!(finished >= 30, "{finished} tests");
        assert!(isos.is_empty(), "{isos:?}");
    }

    #[test]
    fn an_isolated_drive_is_readmitted_after_passing_its_tests_again() {
        let c = cfg();
        let mut ch = JointChecks::<1, 2>::new(&c);
        // Drive 1 dead until 2 s.
        let mut v = 0.0f32;
        let mut pending = [0.0f32; 4];
        let mut log = Vec::new();
        for k in 0..6000u32 {
            let t = k as f32 * DT;
            let gain = if t < 2.0 { [0.0, 1.0] } else { [1.0, 1.0] };
            let (mut ev, mut iso) = ([None], [[None; 2]]);
            let exc =
                parts::<1>(ch.period(&c, &[bump(t)], &[v], &|_, _| Ok(()), &mut ev, &mut iso));
            pending.rotate_left(1);
            pending[3] = gain[0] * exc[0][0] + gain[1] * exc[0][1];
            v += 0.7 * pending[2] * DT;
            for (j, e) in iso[0].iter().enumerate() {
                if let Some(e) = e {
                    log.push((k, j, *e));
                }
            }
        }
        assert!(
            matches!(log[0], (_, 0, IsolationEvent::Flagged(_))),
            "{log:?}"
        );
        let (k, j, e) = log[1];
        assert_eq!((j, e), (0, IsolationEvent::Cleared), "{log:?}");
        // Tested at 2.57 s (still dead: the first after 1.57 s is before 2 s), then passes at
        // about 2.6 s and 3.6 s.
        assert!((3000..4000).contains(&k), "cleared at period {k}");
        assert_eq!(log.len(), 2);
    }

    /// One period of joints at rest with 1 mrad of error and every drive usable: the
    /// excitation and the events.
    fn quiet<const J: usize>(
        ch: &mut JointChecks<J, 2>,
        c: &JointCheckConfig<J>,
    ) -> (Option<Excitation>, [Option<CheckEvent>; J]) {
        let (mut ev, mut iso) = ([None; J], [[None; 2]; J]);
        let x = ch.period(c, &[0.001; J], &[0.0; J], &|_, _| Ok(()), &mut ev, &mut iso);
        (x, ev)
    }

    /// Self-tests take the joints in turn, also when a test outlasts the self-test interval
    /// (the first joint was then due again at every start, and the second never tested).
    #[test]
    fn self_tests_take_the_joints_in_turn() {
        let c = JointCheckConfig {
            half_periods: [24; 2],
            self_test_periods: 100,
            ..cfg()
        };
        assert!(c.test_periods(0) > c.self_test_periods);
        let mut ch = JointChecks::<2, 2>::new(&c);
        let mut started = [0u32; 2];
        for _ in 0..5000 {
            let (_, ev) = quiet(&mut ch, &c);
            for (i, e) in ev.iter().enumerate() {
                started[i] += u32::from(matches!(e, Some(CheckEvent::Started { .. })));
            }
        }
        // 4 s after the 1 s warm-up, 194 ms a test: about 20, alternating.
        assert!(started[0] >= 9 && started[1] >= 9, "{started:?}");
        assert!(started[0].abs_diff(started[1]) <= 1, "{started:?}");
    }

    /// The excitation is +-d by halves in the Thue-Morse order, 0 in the first period of each
    /// half that changes sign, and nothing over the lag at the end.
    #[test]
    fn the_excitation_passes_through_zero_where_its_sign_changes() {
        let c = JointCheckConfig {
            excitation_nm: [2.0],
            half_periods: [4],
            self_test_periods: 100,
            ..cfg()
        };
        let mut ch = JointChecks::<1, 2>::new(&c);
        let mut parts = Vec::new();
        let mut started = None;
        for k in 0..2000u32 {
            let (x, ev) = quiet(&mut ch, &c);
            if matches!(ev[0], Some(CheckEvent::Started { .. })) && started.is_none() {
                started = Some(k);
            }
            if let Some(s) = started
                && k - s < c.test_periods(0)
            {
                parts.push(x.map_or(0.0, |x| x.nm));
            }
        }
        #[rustfmt::skip]
        let want = [
            2.0, 2.0, 2.0, 2.0,  0.0, -2.0, -2.0, -2.0,  -2.0, -2.0, -2.0, -2.0,
            0.0, 2.0, 2.0, 2.0,  0.0, -2.0, -2.0, -2.0,  0.0, 2.0, 2.0, 2.0,
            2.0, 2.0, 2.0, 2.0,  0.0, -2.0, -2.0, -2.0,  0.0,
        ];
        assert_eq!(parts, want);
    }

    /// Self-tests of two joints, joint 1's drive 2 delivering `weak(k)` of its part in period k
    /// under velocity noise: each test's joint and verdict, in order, and the period it ended.
    #[allow(clippy::type_complexity)]
    fn turns(
        c: &JointCheckConfig<2>,
        weak: impl Fn(u32) -> f32,
    ) -> Vec<(usize, f32, Option<usize>, Again, u32)> {
        turns_with_room(c, weak, |_| true)
    }

    /// [`turns`] where joint 1 has room for the excitation in the periods `room(k)` says.
    #[allow(clippy::type_complexity)]
    fn turns_with_room(
        c: &JointCheckConfig<2>,
        weak: impl Fn(u32) -> f32,
        room: impl Fn(u32) -> bool,
    ) -> Vec<(usize, f32, Option<usize>, Again, u32)> {
        let mut ch = JointChecks::<2, 2>::new(c);
        let mut x = 0x9e37_79b9u32;
        let mut noise = || 0.0005 * xorshift(&mut x);
        let (mut v, mut pending) = (0.0f32, [0.0f32; 2]);
        let mut out = Vec::new();
        for k in 0..4000 {
            let (mut ev, mut iso) = ([None; 2], [[None; 2]; 2]);
            let qd = [v + noise(), noise()];
            let usable = |i: usize, _: usize| {
                if i == 0 && !room(k) {
                    Err(AbortReason::NoRoom)
                } else {
                    Ok(())
                }
            };
            let exc = parts::<2>(ch.period(c, &[0.001; 2], &qd, &usable, &mut ev, &mut iso));
            pending.rotate_left(1);
            pending[1] = exc[0][0] + weak(k) * exc[0][1];
            v += 0.7 * pending[0] * DT;
            for (i, e) in ev.iter().enumerate() {
                if let Some(CheckEvent::Finished {
                    t, named, again, ..
                }) = *e
                {
                    out.push((i, t, named, again, k));
                }
            }
        }
        out
    }

    /// A test that names nobody but comes within a factor 2 of `t_crit` is repeated at once,
    /// ahead of the other joint's turn, and only once; one further from it is not.
    #[test]
    fn a_close_call_is_tested_again_at_once_and_only_once() {
        let base = JointCheckConfig {
            self_test_periods: 100,
            t_crit: f32::INFINITY,
            ..cfg()
        };
        // Drive 2 delivers half its part: a response some standard errors out, every test.
        let t = turns(&base, |_| 0.5)[0].1.abs();
        assert!(t.is_finite() && t > 3.0, "{t}");
        let close = JointCheckConfig {
            t_crit: 1.5 * t,
            ..base
        };
        let seq = turns(&close, |_| 0.5);
        assert!(seq.len() >= 6, "{seq:?}");
        assert_eq!(
            (seq[0].0, seq[0].2, seq[0].3),
            (0, None, Again::Close),
            "{seq:?}"
        );
        // The repeat is joint 1's again, and is not repeated whatever it says.
        assert_eq!((seq[1].0, seq[1].3), (0, Again::No), "{seq:?}");
        assert_eq!(seq[2].0, 1, "{seq:?}");
        // With no room for 10 periods after the close call, the repeat waits for it, ahead of
        // joint 2's turn.
        let (k0, n) = (seq[0].4, close.test_periods(0));
        let waits = turns_with_room(&close, |_| 0.5, |k| !(k0 < k && k <= k0 + 10));
        assert_eq!((waits[0].0, waits[0].4), (0, k0), "{waits:?}");
        assert_eq!((waits[1].0, waits[1].4), (0, k0 + 10 + n), "{waits:?}");
        let far = JointCheckConfig {
            t_crit: 3.0 * t,
            ..base
        };
        let seq = turns(&far, |_| 0.5);
        assert_eq!((seq[0].0, seq[0].3), (0, Again::No), "{seq:?}");
        assert_eq!(seq[1].0, 1, "{seq:?}");
    }

    /// A test that loses its room under a drive's torque limit (its joint's commands within d
    /// of it) waits for room again ahead of the other joint's turn, at most a test's length,
    /// and once in a row.
    #[test]
    fn a_test_without_room_waits_for_it_ahead_of_the_other_joint() {
        let c = JointCheckConfig {
            self_test_periods: 100,
            ..cfg()
        };
        let n = c.test_periods(0);
        // Each start and abort, with its period and joint, where joint 1 has no room over the
        // periods `gaps`.
        let events = |gaps: &[(u32, u32)]| {
            let mut ch = JointChecks::<2, 2>::new(&c);
            let mut out = Vec::new();
            for k in 0..3000u32 {
                let usable = |i: usize, _: usize| {
                    if i == 0 && gaps.iter().any(|&(a, b)| (a..b).contains(&k)) {
                        Err(AbortReason::NoRoom)
                    } else {
                        Ok(())
                    }
                };
                let (mut ev, mut iso) = ([None; 2], [[None; 2]; 2]);
                ch.period(&c, &[0.001; 2], &[0.0; 2], &usable, &mut ev, &mut iso);
                for (i, e) in ev.iter().enumerate() {
                    match e {
                        Some(CheckEvent::Started { .. }) => out.push((k, i, true)),
                        Some(CheckEvent::Aborted { .. }) => out.push((k, i, false)),
                        _ => {}
                    }
                }
            }
            out
        };
        let s0 = events(&[])[0].0;
        assert_eq!(events(&[])[..2], [(s0, 0, true), (s0 + n, 1, true)]);
        // Room lost 10 periods into joint 1's test, back 20 periods later: joint 1 again, at
        // once, and joint 2 after it.
        let seq = events(&[(s0 + 10, s0 + 30)]);
        assert_eq!(
            seq[..4],
            [
                (s0, 0, true),
                (s0 + 10, 0, false),
                (s0 + 30, 0, true),
                (s0 + 30 + n, 1, true)
            ],
            "{seq:?}"
        );
        // Lost again in the test that waited: joint 2's turn comes next.
        let seq = events(&[(s0 + 10, s0 + 30), (s0 + 35, s0 + 40)]);
        assert_eq!(
            seq[3..5],
            [(s0 + 35, 0, false), (s0 + 36, 1, true)],
            "{seq:?}"
        );
        // No room for longer than a test: joint 2's turn once it is over.
        let seq = events(&[(s0 + 10, s0 + 10 + 2 * n)]);
        assert_eq!(
            seq[1..3],
            [(s0 + 10, 0, false), (s0 + 10 + n, 1, true)],
            "{seq:?}"
        );
    }

    /// Below `confirm_below_t`, a naming waits for a second test at once: a drive that keeps
    /// missing its part is named by it, one that missed it in the first test only (a command
    /// frame lost where the excitation steps) is not.
    #[test]
    fn a_naming_below_confirm_below_t_waits_for_a_second_test() {
        let base = JointCheckConfig {
            // Beyond min_response_rad_s2 with 15 % of the part missing.
            excitation_nm: [4.0; 2],
            self_test_periods: 100,
            t_crit: f32::INFINITY,
            ..cfg()
        };
        let first = turns(&base, |_| 0.5)[0];
        let t = first.1.abs();
        let c = JointCheckConfig {
            t_crit: 0.7 * t,
            confirm_below_t: 1.5 * t,
            ..base
        };
        let seq = turns(&c, |_| 0.5);
        assert_eq!(
            (seq[0].0, seq[0].2, seq[0].3),
            (0, None, Again::Confirm(1)),
            "{seq:?}"
        );
        assert_eq!((seq[1].0, seq[1].2), (0, Some(1)), "{seq:?}");
        // Less weak in the second: below t_crit alone, but within a factor 2 of it.
        let seq = turns(&c, |k| if k <= first.4 { 0.5 } else { 0.85 });
        assert!(
            (0.5 * c.t_crit..c.t_crit).contains(&seq[1].1.abs()),
            "{seq:?}"
        );
        assert_eq!((seq[1].0, seq[1].2), (0, Some(1)), "{seq:?}");
        // Weak in the first test only.
        let seq = turns(&c, |k| if k <= first.4 { 0.5 } else { 1.0 });
        assert_eq!(seq[0].3, Again::Confirm(1), "{seq:?}");
        assert_eq!(
            (seq[1].0, seq[1].2, seq[1].3),
            (0, None, Again::No),
            "{seq:?}"
        );
        assert!(seq.iter().all(|x| x.2.is_none()), "{seq:?}");
        // Off (0), the first test names it.
        let now = JointCheckConfig {
            confirm_below_t: 0.0,
            ..c
        };
        assert_eq!(turns(&now, |_| 0.5)[0].2, Some(1));
    }

    /// Each joint's test has its own excitation and halves: the tested pair gets that joint's
    /// d, over eight of that joint's halves and the lag.
    #[test]
    fn each_joint_is_excited_with_its_own_size_and_halves() {
        let c = JointCheckConfig {
            excitation_nm: [12.0, 2.0],
            half_periods: [12, 5],
            self_test_periods: 100,
            ..cfg()
        };
        let mut ch = JointChecks::<2, 2>::new(&c);
        // Per joint: periods from a start to the next event (its end), the largest part seen.
        let (mut len, mut peak) = ([Vec::new(), Vec::new()], [0.0f32; 2]);
        let mut since = [None::<u32>; 2];
        for k in 0..4000u32 {
            let (x, ev) = quiet(&mut ch, &c);
            if let Some(x) = x {
                peak[x.joint] = peak[x.joint].max(x.nm.abs());
            }
            for (i, e) in ev.iter().enumerate() {
                match e {
                    Some(CheckEvent::Started { .. }) => since[i] = Some(k),
                    Some(CheckEvent::Finished { .. }) => {
                        len[i].extend(since[i].take().map(|s| k - s + 1));
                    }
                    _ => {}
                }
            }
        }
        assert_eq!(peak, [12.0, 2.0]);
        assert!(len[0].len() >= 5 && len[1].len() >= 5, "{len:?}");
        assert!(len[0].iter().all(|&n| n == c.test_periods(0)), "{len:?}");
        assert!(len[1].iter().all(|&n| n == c.test_periods(1)), "{len:?}");
        assert_eq!((c.test_periods(0), c.test_periods(1)), (97, 41));
    }

    #[test]
    fn a_test_whose_drive_leaves_control_is_aborted_and_names_nobody() {
        let c = cfg();
        let mut ch = JointChecks::<1, 2>::new(&c);
        let mut got = Vec::new();
        for k in 0..2000u32 {
            let t = k as f32 * DT;
            let usable = |_: usize, j: usize| {
                if j == 0 || k < 1520 {
                    Ok(())
                } else {
                    Err(AbortReason::LeftControl)
                }
            };
            let (mut ev, mut iso) = ([None], [[None; 2]]);
            let exc = parts::<1>(ch.period(&c, &[bump(t)], &[0.0], &usable, &mut ev, &mut iso));
            if k > 1520 {
                assert_eq!(exc, [[0.0; 2]], "no excitation once aborted");
            }
            assert_eq!(iso, [[None; 2]]);
            got.extend(ev[0]);
        }
        assert!(
            matches!(
                got[..],
                [
                    CheckEvent::Started { .. },
                    CheckEvent::Aborted {
                        drive: 1,
                        why: AbortReason::LeftControl
                    }
                ]
            ),
            "{got:?}"
        );
    }

    /// The log says which drive stopped a test, and why.
    #[test]
    fn an_aborted_test_names_its_drive_and_the_reason() {
        let ev = |drive, why| format!("{}", CheckEvent::Aborted { drive, why });
        assert_eq!(
            ev(1, AbortReason::NoRoom),
            "aborted: drive 2 has no room for the excitation under its torque limit"
        );
        assert_eq!(
            ev(0, AbortReason::LeftControl),
            "aborted: drive 1 left control"
        );
        assert_eq!(ev(0, AbortReason::Flagged), "aborted: drive 1 was flagged");
    }

    #[test]
    fn off_it_excites_nothing_and_no_input_makes_it_panic() {
        let mut ch = JointChecks::<2, 2>::new(&JointCheckConfig::DEFAULT);
        let (mut ev, mut iso) = ([None; 2], [[None; 2]; 2]);
        let off = JointCheckConfig::<2>::DEFAULT;
        let x = ch.period(
            &off,
            &[1.0; 2],
            &[1.0; 2],
            &|_, _| Ok(()),
            &mut ev,
            &mut iso,
        );
        assert_eq!(x, None);
        let c = JointCheckConfig {
            half_periods: [0; 2],
            bucket_periods: 0,
            lag_periods: 0,
            ..cfg()
        };
        for k in 0..5000u32 {
            let bad = [f32::NAN, f32::INFINITY, -0.0, 1e38, f32::MIN_POSITIVE][k as usize % 5];
            let x = ch.period(
                &c,
                &[bad, 1.0],
                &[bad; 2],
                &|_, _| {
                    if k % 7 != 0 {
                        Ok(())
                    } else {
                        Err(AbortReason::NoRoom)
                    }
                },
                &mut ev,
                &mut iso,
            );
            assert!(parts::<2>(x).iter().flatten().all(|v| v.is_finite()));
        }
    }
}
