//! Which drive failed (`cycle::isolation`), closed loop: each physical fault kind on each drive,
//! at start times spread over the paper's reference, is flagged within 20 ms of its onset, named
//! as the kind it is, with its torque or effectiveness; no other drive is flagged, and a run
//! without faults flags nothing.

use closed_loop_tests::{Fault, drive, paper_with_faults, run};
use cycle::{FailureKind, IsolationEvent};
use host_sim::{ControllerKind, Precision};
use manipulator::FaultKind;

type Events = Vec<(f64, usize, usize, IsolationEvent)>;

fn events(faults: &[Fault]) -> Events {
    let o = run(
        &paper_with_faults(faults),
        ControllerKind::Paper,
        Precision::F64,
    );
    o.run.isolation_events
}

fn flags(ev: &Events) -> Vec<(f64, usize, usize, FailureKind)> {
    ev.iter()
        .filter_map(|&(t, i, j, e)| match e {
            IsolationEvent::Flagged(k) => Some((t, i, j, k)),
            _ => None,
        })
        .collect()
}

#[test]
fn the_paper_scenario_names_both_stuck_drives_within_20_ms() {
    let o = run(
        &host_sim::Scenario::paper(),
        ControllerKind::Paper,
        Precision::F64,
    );
    let f = flags(&o.run.isolation_events);
    assert_eq!(f.len(), 2, "{f:?}");
    for (t, i, j, k) in f {
        assert_eq!(j, 1, "drive 2 of each joint");
        let stuck = [-5.0, -2.0][i];
        assert_eq!(
            k,
            FailureKind::Stuck { torque_nm: stuck },
            "joint {}",
            i + 1
        );
        assert!((5.0..5.02).contains(&t), "flagged at {t}");
    }
    // Both cleared after the repair at 10 s, within ten reports (150 ms) and a period.
    let cleared: Vec<_> = o
        .run
        .isolation_events
        .iter()
        .filter(|e| e.3 == IsolationEvent::Cleared)
        .map(|e| e.0)
        .collect();
    assert_eq!(cleared.len(), 2);
    assert!(
        cleared.iter().all(|t| (10.0..10.17).contains(t)),
        "{cleared:?}"
    );
}

#[test]
fn no_fault_no_flag() {
    assert_eq!(events(&[]), vec![]);
}

/// 4 kinds x 4 drives x 3 onsets, 3 s each: flagged within 20 ms of the departure reaching
/// 2 Nm or 10 % of the command (and the floor) beyond the range of the commands the drive may
/// still be following, for a report interval (at the onset, unless the drive fails at about the torque it was commanded), as the
/// kind it is (a frozen drive is stuck at the torque of its onset: either
/// name is right), and nothing else flagged.
#[test]
fn every_kind_on_every_drive_is_flagged_within_20_ms_as_itself() {
    let kinds = [
        FaultKind::Stuck { torque_nm: 6.0 },
        FaultKind::Idle,
        FaultKind::LossOfEffectiveness { effectiveness: 0.3 },
        FaultKind::StuckAtLast,
    ];
    for (n, kind) in kinds.into_iter().enumerate() {
        for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            let start = 2.0 + 3.7 * ((n * 4 + i * 2 + j) % 3) as f64;
            let faults = [(i, j, drive(kind), start, Some(start + 3.0))];
            let s = paper_with_faults(&faults);
            let o = run(&s, ControllerKind::Paper, Precision::F64);
            let ev = o.run.isolation_events;
            let f = flags(&ev);
            // When the drive's torque first leaves the range of its last commands (those it
            // may still be following: `cycle::control::RESPONSE_PERIODS`) by 2 Nm or 10 % of
            // the command, and at least the monitor's floor.
            let tr = &o.run.trace;
            let (cmd, got) = (tr.joint(i).cmd(), tr.drive_col(i, j));
            let floor = f64::from(cycle::IsolationConfig::DEFAULT.floor_nm);
            let rows: Vec<&[f64]> = tr.iter_rows().collect();
            let window = cycle::control::RESPONSE_PERIODS;
            let beyond = |k: usize| {
                let r = rows[k];
                let (lo, hi) = rows[k - window..=k]
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
                        (l.min(x[cmd]), h.max(x[cmd]))
                    });
                let away = (lo - r[got]).max(r[got] - hi);
                away >= (0.1 * r[cmd].abs()).clamp(floor, 2.0)
            };
            // Established: beyond at every period of one report interval from there (a
            // departure that comes and goes between two reports is not one a report can show).
            let interval = (s.bus.torques_ms as usize).max(1);
            let departs = (window..rows.len().saturating_sub(interval))
                .find(|&k| rows[k][0] >= start && (k..k + interval).all(beyond))
                .map(|k| rows[k][0]);
            let what = format!(
                "{kind:?} on joint {} drive {} at {start} s: {ev:?}",
                i + 1,
                j + 1
            );
            assert!(!f.is_empty(), "not flagged: {what}");
            let (t, fi, fj, _) = f[0];
            // The kind it looks like once the reports have come in: the last naming before it
            // clears (the first may be a guess: 0.3 x a command near zero is within the floor
            // of 0 Nm, which is idle until the command grows).
            let k = ev
                .iter()
                .rev()
                .find_map(|e| match e.3 {
                    IsolationEvent::Flagged(k) | IsolationEvent::Reclassified(k) => Some(k),
                    IsolationEvent::Cleared => None,
                })
                .expect("named");
            assert_eq!((fi, fj), (i, j), "{what}");
            assert!(
                f.iter().all(|e| (e.1, e.2) == (i, j)),
                "another drive flagged: {what}"
            );
            let departs = departs.expect("the fault departs from the command");
            let ms = (t - departs) * 1e3;
            eprintln!(
                "flagged {ms:.1} ms after the departure: {kind:?} joint {} drive {}",
                i + 1,
                j + 1
            );
            assert!(
                (0.0..20.0).contains(&ms),
                "flagged {ms:.1} ms after the departure at {departs} s: {what}"
            );
            match (kind, k) {
                // Stuck at about the torque it had: it looks frozen, and is, at that torque.
                (
                    FaultKind::Stuck { torque_nm },
                    FailureKind::Stuck { torque_nm: x } | FailureKind::Frozen { torque_nm: x },
                ) => assert!((x - torque_nm as f32).abs() < 1e-3, "{what}"),
                (FaultKind::Idle, FailureKind::Idle) => {}
                (
                    FaultKind::LossOfEffectiveness { effectiveness },
                    FailureKind::Loss { effectiveness: x },
                ) => assert!((x - effectiveness as f32).abs() < 0.02, "{what}"),
                (
                    FaultKind::StuckAtLast,
                    FailureKind::Frozen { .. } | FailureKind::Stuck { .. },
                ) => {}
                // Frozen at a torque within the floor of 0 Nm: that is idle.
                (FaultKind::StuckAtLast, FailureKind::Idle) => {
                    let held = tr.iter_rows().find(|r| r[0] >= start).map(|r| r[got]);
                    assert!(held.is_some_and(|x| x.abs() < floor), "{held:?}: {what}");
                }
                _ => panic!("named {k:?}: {what}"),
            }
        }
    }
}

fn with_reallocation(mut s: host_sim::Scenario, on: bool) -> host_sim::Scenario {
    s.isolation.reallocate = on;
    s
}

/// `s` with re-allocation off (the paper's compensation alone) and on.
fn side_by_side(
    s: &host_sim::Scenario,
) -> (closed_loop_tests::Outcome, closed_loop_tests::Outcome) {
    let with = |on| {
        run(
            &with_reallocation(s.clone(), on),
            ControllerKind::Paper,
            Precision::F64,
        )
    };
    (with(false), with(true))
}

/// Max |column| over rows with `from <= t < to`.
fn max_abs(o: &closed_loop_tests::Outcome, col: usize, from: f64, to: f64) -> f64 {
    o.max_abs(col, from, to)
}

/// The paper scenario with re-allocation against the paper's compensation alone (the issue's
/// figures: 0.0289 / 0.0267 rad in the fault window, a 36.5 Nm spike at the repair): the fault
/// window's max |e| at most half of it on both joints, the repair spike at most 60 % of it.
#[test]
fn reallocation_halves_the_paper_scenarios_fault_bump_and_cuts_its_repair_spike() {
    let (off, on) = side_by_side(&host_sim::Scenario::paper());
    assert!(on.inside() && off.inside());
    let tr = &on.run.trace;
    for i in 0..2 {
        let e = tr.joint(i).e();
        let (e_off, e_on) = (max_abs(&off, e, 5.0, 10.0), max_abs(&on, e, 5.0, 10.0));
        assert!(
            e_on <= 0.5 * e_off,
            "joint {}: {e_on} rad with re-allocation, {e_off} without",
            i + 1
        );
        // Whatever the paper's compensation does: half the figures.
        assert!(e_on <= 0.5 * [0.0289, 0.0267][i], "joint {}: {e_on}", i + 1);
    }
    let joint1 = tr.joint(0).joint();
    let (spike_off, spike_on) = (
        max_abs(&off, joint1, 10.0, 10.3),
        max_abs(&on, joint1, 10.0, 10.3),
    );
    assert!(spike_off > 36.0, "{spike_off}");
    assert!(
        spike_on <= 0.6 * spike_off,
        "{spike_on} Nm against {spike_off}"
    );
    // Off, the flagged drive keeps the law's command; cleared, both are back to it.
    let tr_off = &off.run.trace;
    for r in tr_off.iter_rows().filter(|r| (5.02..10.0).contains(&r[0])) {
        assert_eq!(r[tr_off.flag_col(0, 1)], 3.0);
        assert_eq!(r[tr_off.cmd_col(0, 1)], r[tr_off.joint(0).cmd()]);
    }
    let last = tr.iter_rows().last().expect("rows");
    assert_eq!(
        (last[tr.flag_col(0, 1)], last[tr.flag_col(1, 1)]),
        (0.0, 0.0)
    );
    // The same drives named at the same times: the monitor does not depend on the allocation.
    assert_eq!(
        flags(&on.run.isolation_events),
        flags(&off.run.isolation_events)
    );
    // While isolated (5.012 s to the clear) joint 1's healthy drive carries the joint: its
    // delivered torque is the joint's less the stuck -5 Nm.
    let (d1, d2) = (tr.drive_col(0, 0), tr.drive_col(0, 1));
    let (c1, c2, f2) = (tr.cmd_col(0, 0), tr.cmd_col(0, 1), tr.flag_col(0, 1));
    for r in tr.iter_rows().filter(|r| (5.02..10.0).contains(&r[0])) {
        // The trace says it: flagged stuck (3), sent the probe, its partner the joint's torque
        // less the stuck drive's.
        assert_eq!((r[f2], r[c2]), (3.0, 0.5), "{r:?}");
        assert!((f64::from(r[c1] as f32) - r[d1]).abs() < 1e-9, "{r:?}");
        assert_eq!(r[d2], -5.0);
        assert!((r[d1] + r[d2] - r[joint1]).abs() < 1e-9);
        assert!(
            (r[joint1] - 2.0 * r[tr.joint(0).cmd()]).abs() < 1e-3,
            "{r:?}"
        );
    }
}

/// Without a fault, re-allocation changes nothing: the same trace, cell for cell.
#[test]
fn reallocation_without_a_fault_sends_the_papers_commands() {
    let (off, on) = side_by_side(&paper_with_faults(&[]));
    let (a, b): (Vec<&[f64]>, Vec<&[f64]>) = (
        off.run.trace.iter_rows().collect(),
        on.run.trace.iter_rows().collect(),
    );
    assert_eq!(a.len(), b.len());
    if let Some(k) = (0..a.len()).find(|&k| a[k] != b[k]) {
        panic!("row {k} differs:\n{:?}\n{:?}", a[k], b[k]);
    }
}

/// Every kind on every drive, re-allocated: the joint stays inside its bounds, its fault-window
/// error is no larger than with the paper's compensation alone, and the drive is flagged as
/// without re-allocation.
#[test]
fn every_kind_reallocated_tracks_at_least_as_well_as_the_paper_compensation() {
    let kinds = [
        FaultKind::Stuck { torque_nm: 6.0 },
        FaultKind::Stuck { torque_nm: -20.0 },
        FaultKind::Idle,
        FaultKind::LossOfEffectiveness { effectiveness: 0.3 },
        FaultKind::StuckAtLast,
    ];
    let mut ratios = Vec::new();
    for kind in kinds {
        for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            let faults = [(i, j, drive(kind), 4.0, Some(7.0))];
            let (off, on) = side_by_side(&paper_with_faults(&faults));
            let what = format!("{kind:?} on joint {} drive {}", i + 1, j + 1);
            assert!(on.inside(), "{what}");
            assert!(!flags(&on.run.isolation_events).is_empty(), "{what}");
            let e = on.run.trace.joint(i).e();
            let (e_off, e_on) = (max_abs(&off, e, 4.0, 7.5), max_abs(&on, e, 4.0, 7.5));
            assert!(e_on <= e_off, "{what}: {e_on} rad against {e_off}");
            ratios.push(e_on / e_off);
        }
    }
    ratios.sort_by(f64::total_cmp);
    eprintln!("fault-window max |e|, re-allocated / paper alone: {ratios:.2?}");
}

/// The paper scenario's `[isolation]` table is the cycle's defaults.
#[test]
fn the_paper_scenarios_isolation_is_the_cycles_default() {
    assert_eq!(
        host_sim::sim::isolation_config(&host_sim::Scenario::paper()),
        cycle::IsolationConfig::DEFAULT
    );
}

/// The soak judges every flag: the soak scenario's two stuck drives are flagged, each within its
/// scheduled fault, none else; a flag with no fault scheduled fails the soak's check.
#[test]
fn a_soak_counts_false_isolations_and_fails_on_one() {
    let s = closed_loop_tests::soak_scenario(30.0);
    assert!(
        s.isolation.reallocate,
        "scenarios/soak.toml runs the product's mode"
    );
    let mut r = closed_loop_tests::soak(&s);
    assert_eq!((r.flags, r.false_flags), (2, 0), "{}", r.table());
    assert!(r.check().is_ok(), "{:?}", r.check());
    r.false_flags = 1;
    r.false_flag_lines = vec!["12.000 s: joint 1 drive 1 (node 1): departs".into()];
    let why = r.check().unwrap_err();
    assert!(
        why.contains("1 drive(s) flagged with no fault scheduled"),
        "{why}"
    );
}

/// `scenarios/campaign-isolation.toml`: 7 faults (stuck at -5, 10 and -20 Nm, idle, frozen,
/// 30 % and 70 % effectiveness) on each of the 4 drives at 4 start times, each with
/// re-allocation off and on (224 cases). Every case holds, every faulted drive is flagged, none
/// other; every kind but frozen within 20 ms of its start (a frozen drive departs from its
/// commands only as they move away from the torque it froze at); re-allocated, the fault
/// window's max |e| is at most half the paper compensation's at the median.
#[test]
fn the_isolation_campaign_flags_every_fault_and_reallocation_halves_the_median_error() {
    let (c, r) = closed_loop_tests::campaign("campaign-isolation.toml");
    assert_eq!(r.results.len(), 224);
    let axis = |k: &str| c.axes.iter().position(|a| a.key == k).expect("axis");
    let (fault, joint, on) = (
        axis("fault.1"),
        axis("fault.1.joint"),
        axis("isolation.reallocate"),
    );
    let mut pairs: std::collections::BTreeMap<Vec<String>, [f64; 2]> = Default::default();
    for case in &r.results {
        let what = format!("{:?}", case.values);
        assert_eq!(case.verdict.as_str(), "held", "{what}");
        assert_eq!(case.false_flags, 0, "{what}");
        let ms = case
            .isolation_ms
            .unwrap_or_else(|| panic!("not flagged: {what}"));
        if !case.values[fault].contains("frozen") {
            assert!(ms < 20.0, "{ms} ms: {what}");
        }
        let i: usize = case.values[joint].parse().expect("joint");
        let mut key = case.values.clone();
        key.remove(on);
        pairs.entry(key).or_default()[usize::from(case.values[on] == "true")] =
            case.max_abs_e_fault_rad[i - 1];
    }
    let mut ratios: Vec<f64> = pairs.values().map(|[off, on]| on / off).collect();
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    assert!(median <= 0.5, "median ratio {median}: {ratios:?}");
    // Where re-allocation is not better, both stay at the law's own tracking error.
    for ([off, on], k) in pairs.values().zip(pairs.keys()) {
        assert!(
            on / off <= 1.1 && (on <= off || *on < 0.006),
            "{k:?}: {on} against {off}"
        );
    }
}

/// `[isolation] idle_hold_ms`: re-allocating, a flagged drive is sent IDLE instead of the probe,
/// and after the hold the recovery path re-arms it for a trial. In the paper scenario both stuck
/// drives go IDLE at their flag, are tried every 1.6 s (the hold, the closed-loop request, the
/// settle) and flagged again at once while stuck, and after the repair at 10 s the next trial
/// keeps them; the tracking is still far better than the paper's compensation alone.
#[test]
fn an_idled_drive_is_tried_again_after_its_hold_and_kept_once_repaired() {
    use cycle::DriveHealth;
    let mut s = host_sim::Scenario::paper();
    s.isolation.reallocate = true;
    s.isolation.idle_hold_ms = Some(1000);
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    assert!(o.inside(), "both joints inside their bounds");
    for (i, flag_s) in [(0, 5.012), (1, 5.005)] {
        let h: Vec<_> = o
            .run
            .health_events
            .iter()
            .filter(|e| e.1 == i && e.2 == 1 && e.0 > 1.0)
            .map(|e| (e.0, e.3))
            .collect();
        assert_eq!(h[0], (flag_s, DriveHealth::Idle), "joint {}: {h:?}", i + 1);
        // Each trial comes a hold after the drive went IDLE: never sooner.
        for w in h.windows(2) {
            if w[0].1 == DriveHealth::Idle {
                assert_eq!(w[1].1, DriveHealth::Settling, "{h:?}");
                assert!(w[1].0 - w[0].0 >= 1.0, "{h:?}");
            }
        }
        let (t_last, last) = *h.last().expect("events");
        assert_eq!(last, DriveHealth::Ok, "{h:?}");
        assert!((10.0..12.0).contains(&t_last), "back at {t_last} s: {h:?}");
        let trials = h.iter().filter(|e| e.1 == DriveHealth::Settling).count();
        assert!((3..=6).contains(&trials), "{trials} trials: {h:?}");
        let f = flags(&o.run.isolation_events);
        let mine: Vec<_> = f.iter().filter(|x| x.1 == i).collect();
        assert_eq!(
            mine.len(),
            trials,
            "flagged at the first and every failed trial: {mine:?}"
        );
        assert!(mine.iter().all(|x| x.0 < 10.0 && x.2 == 1), "{mine:?}");
        // Better than the paper's compensation alone (0.0290 / 0.0267 rad): at most half of it.
        let e = o.summary.joints[i]
            .max_abs_e_fault_rad
            .expect("fault window");
        assert!(e <= 0.5 * [0.0290, 0.0267][i], "joint {}: {e}", i + 1);
    }
}
