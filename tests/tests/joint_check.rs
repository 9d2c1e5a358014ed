//! Faults the drives' estimates hide (`cycle::joint_check`), closed loop: the paper's two stuck
//! drives, each reporting the torque it was asked for, are invisible to the torque monitors and
//! named by the joint check within 200 ms of their onset, and re-admitted once repaired; the
//! excitation leaves the tracking as it was; a run without faults, tested every 0.4 s, names
//! nobody.

use closed_loop_tests::{Outcome, run};
use cycle::{CheckEvent, FailureKind, IsolationEvent};
use host_sim::{ControllerKind, Precision, Scenario};

/// The paper's scenario, its faults hidden from the drives' estimates, the check `on` or off.
fn hidden(on: bool) -> Scenario {
    let mut s = Scenario::paper();
    for f in &mut s.faults {
        f.hides_torque = true;
    }
    s.joint_check.enabled = on;
    s
}

fn go(s: &Scenario) -> Outcome {
    run(s, ControllerKind::Paper, Precision::F64)
}

fn flags(o: &Outcome) -> Vec<(f64, usize, usize, FailureKind)> {
    o.run
        .isolation_events
        .iter()
        .filter_map(|&(t, i, j, e)| match e {
            IsolationEvent::Flagged(k) => Some((t, i, j, k)),
            _ => None,
        })
        .collect()
}

/// Both joints' max |e| over `[a, b)` s of `b_run` within `frac` of `a_run`'s.
fn tracks_as(a_run: &Outcome, b_run: &Outcome, (a, b): (f64, f64), frac: f64, what: &str) {
    for i in 0..2 {
        let col = a_run.run.trace.joint(i).e();
        let (ea, eb) = (a_run.max_abs(col, a, b), b_run.max_abs(col, a, b));
        assert!(
            (eb - ea).abs() <= frac * ea,
            "joint {}: max |e| {eb} {what}, {ea} without",
            i + 1
        );
    }
}

#[test]
fn hidden_stuck_drives_are_named_by_the_joint_check_within_200_ms_and_readmitted_after_repair() {
    let off = go(&hidden(false));
    assert_eq!(
        flags(&off),
        vec![],
        "the monitors cannot see a fault the estimate hides"
    );
    let on = go(&hidden(true));
    let f = flags(&on);
    assert_eq!(f.len(), 2, "{f:?}\n{:?}", on.run.check_events);
    for (t, i, j, k) in &f {
        assert_eq!(*j, 1, "drive 2 of joint {} is the stuck one: {f:?}", i + 1);
        assert!(matches!(k, FailureKind::Hidden { .. }), "{k:?}");
        assert!(
            (5.0..=5.2).contains(t),
            "joint {} named at {t} s, not within 200 ms of 5 s",
            i + 1
        );
    }
    assert_eq!(
        f.iter().map(|x| x.1).collect::<Vec<_>>(),
        vec![0, 1],
        "both joints"
    );
    // Tested again every second while stuck (named each time), cleared after two passes once
    // repaired at 10 s.
    let cleared: Vec<_> = on
        .run
        .isolation_events
        .iter()
        .filter(|e| e.3 == IsolationEvent::Cleared)
        .collect();
    assert_eq!(cleared.len(), 2, "{:?}", on.run.isolation_events);
    for (t, _, j, _) in cleared {
        assert_eq!(*j, 1);
        assert!(
            (10.0..12.5).contains(t),
            "cleared at {t} s: {:?}",
            on.run.check_events
        );
    }
    // The excitation leaves the tracking as it was: report only (no re-allocation), the
    // fault window's max |e| within 5 % of the run without the check.
    tracks_as(&off, &on, (5.0, 10.0), 0.05, "with the check");
}

/// The paper scenario without faults, every joint self-tested every 0.4 s, and every 0.1 s (one
/// joint or the other always under test, as the hidden campaign runs it): no test names a drive,
/// and the tracking is the untested run's.
#[test]
fn a_run_without_faults_tested_every_400_ms_names_nobody_and_tracks_as_without() {
    let mut s = Scenario::paper();
    s.faults.clear();
    let plain = go(&s);
    for (self_test_ms, at_least) in [(400.0, 80), (100.0, 300)] {
        s.joint_check.enabled = true;
        s.joint_check.self_test_ms = self_test_ms;
        let tested = go(&s);
        let finished: Vec<_> = tested
            .run
            .check_events
            .iter()
            .filter_map(|e| match e.2 {
                CheckEvent::Finished { named, t, .. } => Some((named, t)),
                _ => None,
            })
            .collect();
        assert!(
            finished.len() >= at_least,
            "{self_test_ms} ms: {} tests",
            finished.len()
        );
        assert!(finished.iter().all(|(n, _)| n.is_none()), "{finished:?}");
        assert_eq!(flags(&tested), vec![]);
        // Healthy pairs cancel: the tracking after the funnel's transient is the untested
        // run's, within a tenth of its error.
        tracks_as(&plain, &tested, (2.0, 20.0), 0.1, "tested");
    }
}

/// Under the soaks' sensing noise, with their excitation sized to it (12 Nm on joint 1, 5 Nm on
/// joint 2: `scenarios/soak.toml`, cut to 20 s and without its faults), a healthy pair still
/// cancels at its joint: the tracking is the untested run's, and no test names a drive.
#[test]
fn the_soaks_larger_excitation_leaves_the_tracking_as_it_was() {
    let mut s = closed_loop_tests::soak_scenario(20.0);
    s.faults.clear();
    assert!(s.joint_check.enabled && s.joint_check.excitation_nm.0[0] >= 10.0);
    let tested = go(&s);
    s.joint_check.enabled = false;
    let plain = go(&s);
    let finished = tested
        .run
        .check_events
        .iter()
        .filter(|e| matches!(e.2, CheckEvent::Finished { .. }))
        .count();
    assert!(finished >= 80, "{finished} tests");
    assert_eq!(flags(&tested), vec![]);
    // Measured: 2e-8 of it apart (a pair's torques at the joint are rounded sums).
    tracks_as(&plain, &tested, (1.5, 20.0), 0.001, "tested");
}

/// `scenarios/hidden.toml` is the scenario these tests build: the paper's, its faults hidden,
/// the check on with its defaults.
#[test]
fn the_shipped_hidden_scenario_is_the_one_tested() {
    let file = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/hidden.toml"
    )))
    .expect("scenarios/hidden.toml loads");
    let built = hidden(true);
    assert_eq!(file.faults, built.faults);
    assert_eq!(file.joint_check, built.joint_check);
    assert_eq!(file.isolation, built.isolation);
    assert_eq!(file.controller, built.controller);
}

/// `scenarios/campaign-hidden.toml`: 7 hidden faults on each drive at 4 start times, with and
/// without re-allocation, the trigger alone or with a self-test every 0.1 s (448 cases). Every
/// case holds its bounds and no drive but the faulted one is ever named; what the trigger names
/// it names within 200 ms; with the self-test every fault is named, all 224 within 200 ms (the
/// slowest a 20 Nm stuck drive whose partner saturates: its test aborted, and the next waited for
/// room rather than for the other joint's turn, 240 ms before).
#[test]
fn the_hidden_campaign_names_only_faulted_drives_and_the_trigger_within_200_ms() {
    let (c, r) = closed_loop_tests::campaign("campaign-hidden.toml");
    assert_eq!(r.results.len(), 448);
    let self_test = c
        .axes
        .iter()
        .position(|a| a.key == "joint_check.self_test_ms")
        .expect("axis");
    let mut named_self_tested = 0;
    for case in &r.results {
        let what = format!("{:?}", case.values);
        assert_eq!(case.verdict.as_str(), "held", "{what}");
        assert_eq!(case.false_flags, 0, "{what}");
        let Some(ms) = case.isolation_ms else {
            continue;
        };
        assert!(ms <= 200.0, "{ms} ms: {what}");
        named_self_tested += usize::from(case.values[self_test] != "0");
    }
    assert_eq!(named_self_tested, 224);
}

/// Re-allocating with `idle_hold_ms`, a drive the check names is sent IDLE as one its monitor
/// flags is: in the paper scenario with both stuck drives hidden, joint 1's goes IDLE in the
/// period it is named, its trial comes a hold later, and each trial while stuck names it again.
/// (Joint 2's test, which starts the period after, is spoiled by that step on joint 1 through the
/// arm's coupling: 3.1 standard errors, named by no test in this run.)
#[test]
fn a_drive_the_check_names_goes_idle_like_a_flagged_one() {
    use cycle::DriveHealth;
    let mut s = hidden(true);
    s.isolation.reallocate = true;
    s.isolation.idle_hold_ms = Some(1000);
    let o = go(&s);
    assert!(o.inside());
    let named: Vec<_> = flags(&o).iter().filter(|x| x.1 == 0).map(|x| x.0).collect();
    assert!(
        named.len() >= 2 && (5.0..=5.2).contains(&named[0]),
        "{named:?}"
    );
    let h: Vec<_> = o
        .run
        .health_events
        .iter()
        .filter(|e| e.1 == 0 && e.2 == 1 && e.0 > 1.0)
        .map(|e| (e.0, e.3))
        .collect();
    assert_eq!(h[0], (named[0], DriveHealth::Idle), "{h:?}");
    assert_eq!(h[1].1, DriveHealth::Settling, "{h:?}");
    assert!(h[1].0 - h[0].0 >= 1.0, "{h:?}");
    // Named again at a trial: IDLE in that period too.
    assert!(h.contains(&(named[1], DriveHealth::Idle)), "{h:?}");
}

/// `scenarios/campaign-hidden-noisy.toml`: the hidden faults under the soaks' sensing noise, with
/// the excitation 1, 2 and 5 Nm or 12 and 5 Nm per joint, in halves of 6, 12 and 24 ms or 16
/// and 8 ms per joint (896 cases). No case leaves its bounds and no healthy drive is ever named,
/// whatever the excitation; what a noisy arm needs to name its faults: 5 Nm in 12 ms halves
/// names every fault on joint 2 (the lighter link), 5 Nm in 24 ms halves most of those on joint
/// 1, where 1 Nm names none; sized per joint (scenarios/soak.toml's), every fault on both
/// joints, most within 200 ms, which no setting of both joints alike reaches on joint 1.
#[test]
fn under_sensing_noise_the_check_names_no_healthy_drive_and_a_larger_excitation_finds_the_faults() {
    let (c, r) = closed_loop_tests::campaign("campaign-hidden-noisy.toml");
    assert_eq!(r.results.len(), 896);
    let axis = |key: &str| {
        c.axes
            .iter()
            .position(|a| a.key == key)
            .expect("the campaign's axis")
    };
    let (joint, exc, half) = (
        axis("fault.1.joint"),
        axis("joint_check.excitation_nm"),
        axis("joint_check.half_ms"),
    );
    let within = |j: &str, nm: &str, ms: &str, max_ms: f64| {
        r.results
            .iter()
            .filter(|case| {
                case.values[joint] == j && case.values[exc] == nm && case.values[half] == ms
            })
            .filter(|case| case.isolation_ms.is_some_and(|t| t <= max_ms))
            .count()
    };
    let named = |j: &str, nm: &str, ms: &str| within(j, nm, ms, f64::INFINITY);
    for case in &r.results {
        let what = format!("{:?}", case.values);
        assert_eq!(case.verdict.as_str(), "held", "{what}");
        assert_eq!(case.false_flags, 0, "{what}");
    }
    // Each (joint, excitation, half) has 28 cases.
    assert_eq!(named("2", "5", "12"), 28);
    assert!(named("1", "5", "24") >= 20, "{}", named("1", "5", "24"));
    assert_eq!(named("1", "1", "6"), 0);
    // Per joint: all 28 on each joint; within 200 ms 17 on joint 1 (at most 1 with both joints
    // alike) and 23 on joint 2; joint 1's median, 117 ms, the lowest of any setting (167 ms with
    // 12 ms halves on both joints, which names 19 within 200 ms).
    let (pj_nm, pj_ms) = ("[12.0, 5.0]", "[16.0, 8.0]");
    assert_eq!(
        (named("1", pj_nm, pj_ms), named("2", pj_nm, pj_ms)),
        (28, 28)
    );
    let fast = (
        within("1", pj_nm, pj_ms, 200.0),
        within("2", pj_nm, pj_ms, 200.0),
    );
    assert!(fast.0 >= 16 && fast.1 >= 22, "{fast:?}");
    // The median of joint 1's 28 (a fault not named counts as never).
    let median_1 = |nm: &str, ms: &str| {
        let mut t: Vec<f64> = r
            .results
            .iter()
            .filter(|case| {
                case.values[joint] == "1" && case.values[exc] == nm && case.values[half] == ms
            })
            .map(|case| case.isolation_ms.unwrap_or(f64::INFINITY))
            .collect();
        assert_eq!(t.len(), 28);
        t.sort_by(f64::total_cmp);
        0.5 * (t[13] + t[14])
    };
    let best = median_1(pj_nm, pj_ms);
    for nm in ["1", "2", "5", pj_nm] {
        for ms in ["6", "12", "24", pj_ms] {
            if (nm, ms) == (pj_nm, pj_ms) {
                continue;
            }
            assert!(median_1(nm, ms) > best, "{nm} Nm, {ms} ms");
            if !nm.starts_with('[') && !ms.starts_with('[') {
                assert!(within("1", nm, ms, 200.0) < fast.0, "{nm} Nm, {ms} ms");
            }
        }
    }
}
