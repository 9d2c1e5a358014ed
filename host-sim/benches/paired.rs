//! The paper run's variants timed in turn, many times in one process: on a shared machine whose
//! speed drifts within seconds (this one's ran the same build at 26 ms and at 45 ms within an
//! hour), the ratio of two runs made milliseconds apart is steadier than either time, and than
//! criterion's, which times one variant for seconds before the next. Prints each variant's
//! median wall time and the median over rounds of its ratio to the run in memory (`f64`, the
//! same run as criterion's `paper_scenario_20s/f64`).
//!
//! `cargo bench -p host-sim --bench paired [-- NAME,NAME...]`: `PAIRED_ROUNDS` rounds (default
//! 60, about 15 s), the variants named (all if none; `f64` always); `-- --test` runs one round.
//! `PAIRED_BLOCK=K` runs each variant K times in a row a round (default 1), as criterion does
//! (one benchmark's iterations back to back): a round's time is then its block's median, and the
//! first run of each block is reported apart, so that a cost one run leaves to the next shows.

use std::hint::black_box;
use std::time::Instant as Wall;

use host_sim::Precision;
use scenario::Scenario;

mod common;
use common::{Noop, Rows, in_memory, streamed, through_writer};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// A count from the environment variable `name` (at least 1), `default` if it is unset or not a
/// number, and 1 under `--test`.
fn count(test: bool, name: &str, default: usize) -> usize {
    if test {
        return 1;
    }
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
        .max(1)
}

fn main() -> Result<(), host_sim::Error> {
    let test = std::env::args().any(|a| a == "--test");
    let rounds = count(test, "PAIRED_ROUNDS", 60);
    let s = Scenario::paper();
    type Variant = (&'static str, Box<dyn Fn(&Scenario) -> Rows>);
    let variants: Vec<Variant> = vec![
        // The trace in memory, no sink.
        ("f64", Box::new(|s| in_memory(s, Precision::F64))),
        // Rows (and frames) handed to a sink that keeps nothing: the hand-over's cost on the
        // loop's side alone.
        ("f64_noop_sink", Box::new(|s| streamed(s, &mut Noop(false)))),
        (
            "f64_noop_sink_frames",
            Box::new(|s| streamed(s, &mut Noop(true))),
        ),
        // As `host-sim run` streams it (criterion's `f64_streamed`), without the frames.
        (
            "f64_streamed_rows_only",
            Box::new(|s| through_writer(s, false, Some(s.steps()))),
        ),
        (
            "f64_streamed",
            Box::new(|s| through_writer(s, true, Some(s.steps()))),
        ),
        // The stream not told how many rows come: whole batches to the end, so the run waits
        // for the last one's formatting.
        (
            "f64_streamed_untold",
            Box::new(|s| through_writer(s, true, None)),
        ),
        // The run in memory while a thread spins on the other CPU, touching no memory: what a
        // busy neighbour costs by itself.
        (
            "f64_beside_a_busy_core",
            Box::new(|s| {
                let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
                let st = stop.clone();
                let h = std::thread::spawn(move || {
                    let mut x = 1u64;
                    while !st.load(std::sync::atomic::Ordering::Relaxed) {
                        for _ in 0..1000 {
                            x = black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                        }
                    }
                    x
                });
                let r = in_memory(s, Precision::F64);
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
                black_box(
                    h.join()
                        .map_err(|_| host_sim::Error::Run("the busy thread".into()))?,
                );
                r
            }),
        ),
    ];
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let chosen: Vec<&Variant> = variants
        .iter()
        .filter(|(n, _)| {
            *n == "f64"
                || filter
                    .as_deref()
                    .is_none_or(|f| f.split(',').any(|f| f == *n))
        })
        .collect();
    for (_, f) in &chosen {
        black_box(f(&s)?);
    }
    let block = count(test, "PAIRED_BLOCK", 1);
    // Per variant: each round's median over its block, and each block's first run.
    let mut ms = vec![Vec::new(); chosen.len()];
    let mut first = vec![Vec::new(); chosen.len()];
    for _ in 0..rounds {
        for (k, (_, f)) in chosen.iter().enumerate() {
            let mut runs = Vec::with_capacity(block);
            for _ in 0..block {
                let t = Wall::now();
                black_box(f(&s)?);
                runs.push(t.elapsed().as_secs_f64() * 1e3);
            }
            first[k].push(runs[0]);
            ms[k].push(median(&mut runs));
        }
    }
    let sim_s = s.duration_s;
    println!(
        "{rounds} rounds, each variant in turn, {block} run(s) in a row; the paper run, {sim_s} s simulated"
    );
    println!(
        "{:<24} {:>10} {:>8} {:>12}{}",
        "variant",
        "median ms",
        "sim s/s",
        "ratio to f64",
        if block > 1 {
            "   first of a block: ms, ratio to f64's"
        } else {
            ""
        }
    );
    let ratio = |a: &[f64], b: &[f64]| {
        let mut r: Vec<f64> = a.iter().zip(b).map(|(a, b)| a / b).collect();
        median(&mut r)
    };
    for (k, (n, _)) in chosen.iter().enumerate() {
        let m = median(&mut ms[k].clone());
        let firsts = if block > 1 {
            format!(
                "   {:>10.3} {:>8.4}",
                median(&mut first[k].clone()),
                ratio(&first[k], &first[0])
            )
        } else {
            String::new()
        };
        println!(
            "{n:<24} {m:>10.3} {:>8.0} {:>12.4}{firsts}",
            sim_s / (m / 1e3),
            ratio(&ms[k], &ms[0])
        );
    }
    Ok(())
}
