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
