//! Benchmarks: one control step (f32, f64; grid and explicit centres), one plant period, and the
//! whole paper scenario. Run with `cargo bench -p host-sim`.
#![allow(clippy::expect_used)] // a benchmark set-up that fails should stop loudly

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use ctrl::{AnyBasis, CentresBasis, Config, Controller, GridBasis, Real, Reference};
use host_sim::{ControllerKind, Precision, Scenario};
use manipulator::{Drive, Plant, PlantState, TwoLinkArm};

fn grid_controller<T: Real>() -> Controller<T, 2, 256> {
    let e0 = [T::lit(0.2), T::lit(-0.2)];
    Controller::new(Config::paper(1e-3), GridBasis::paper(), e0).expect("valid paper configuration")
}

fn centres_controller<T: Real>() -> Controller<T, 2, 256, AnyBasis<T, 2, 256>> {
    let mut c = CentresBasis::<T, 2, 256>::new();
    for k in 0..256usize {
        let mut v = [[T::zero(); 2]; 4];
        for (d, x) in v.iter_mut().flatten().enumerate() {
            *x = if (k >> (7 - d)) & 1 == 0 {
                -T::one()
            } else {
                T::one()
            };
        }
        c.push(v, T::lit(2.0)).expect("valid paper configuration");
    }
    let e0 = [T::lit(0.2), T::lit(-0.2)];
    Controller::new(Config::paper(1e-3), AnyBasis::Centres(c), e0)
        .expect("valid paper configuration")
}

fn bench_step(c: &mut Criterion) {
    let reference = Reference::paper();
    let mut g = c.benchmark_group("control_step");
    macro_rules! step_bench {
        ($name:expr, $ctrl:expr, $t:ty) => {{
            let mut ctl = $ctrl;
            let mut k = 0u64;
            g.bench_function($name, |b| {
                b.iter(|| {
                    k += 1;
                    let t = (k % 20_000) as f64 * 1e-3;
                    let r = reference.sample::<$t>(t);
                    let q: [$t; 2] = [r.q_rad[0] + 0.01 as $t, r.q_rad[1] - 0.01 as $t];
                    black_box(ctl.step(t as $t, black_box(&q), &[0.1, -0.1], &r))
                })
            });
        }};
    }
    step_bench!("f32_grid256", grid_controller::<f32>(), f32);
    step_bench!("f64_grid256", grid_controller::<f64>(), f64);
    step_bench!("f32_centres256", centres_controller::<f32>(), f32);
    step_bench!("f64_centres256", centres_controller::<f64>(), f64);
    g.finish();
}

fn bench_plant(c: &mut Criterion) {
    let d = || Drive::new(50.0).expect("positive limit");
    let state = PlantState {
        q_rad: [0.2, 1.8],
        q_dot_rad_s: [0.0, 0.0],
    };
    let mut p = Plant::new(TwoLinkArm::paper(), state, [[d(), d()], [d(), d()]], 10);
    let mut k = 0u64;
    c.bench_function("plant_period_10_substeps", |b| {
        b.iter(|| {
            k += 1;
            let u = if k % 2000 < 1000 { 1.0 } else { -1.0 };
            black_box(p.step(0.0, &[[4.0 * u, 4.0 * u], [u, u]], 1e-3))
        })
    });
}

fn bench_scenario(c: &mut Criterion) {
    let s = Scenario::paper();
    let mut g = c.benchmark_group("paper_scenario_20s");
    g.sample_size(10);
    for (name, p) in [("f64", Precision::F64), ("f32", Precision::F32)] {
        g.bench_function(name, |b| {
            b.iter(|| {
                host_sim::simulate(&s, ControllerKind::Paper, p, &mut |_| {})
                    .map(|r| r.trace.rows())
            })
        });
    }
    // As `host-sim run` does it: every row handed to the CSV writer's thread as it is made (into
    // a sink, so the disk does not enter the figure) and fed to the running summary, every frame
    // (if `.1`) to the same thread for the exact-stuffing count; timed until the thread is done.
    struct Csv(host_sim::trace::CsvStream, bool);
    impl host_sim::sim::RunSink for Csv {
        fn row(&mut self, _now: seam::Instant, cells: &[f64]) -> Result<(), host_sim::Error> {
            self.0
                .row(cells)
                .map_err(|e| host_sim::Error::io("sink", e))
        }
        fn wants_frames(&self) -> bool {
            self.1
        }
        fn frames(&mut self, _now: seam::Instant, _from_drives: bool, f: &[seam::RawFrame]) {
            let _ = self.0.frames(f);
        }
    }
    // A sink that keeps nothing, taking the frames too if `.0`: what handing rows (and frames)
    // over costs without the writer.
    struct Noop(bool);
    impl host_sim::sim::RunSink for Noop {
        fn row(&mut self, _now: seam::Instant, cells: &[f64]) -> Result<(), host_sim::Error> {
            std::hint::black_box(cells);
            Ok(())
        }
        fn wants_frames(&self) -> bool {
            self.0
        }
        fn frames(&mut self, _now: seam::Instant, _from_drives: bool, f: &[seam::RawFrame]) {
            std::hint::black_box(f);
        }
    }
    let layout = host_sim::trace::Trace::new(2, 2, 0);
    // The run as `host-sim run` streams it, every row to `sink`.
    let streamed = |sink: &mut dyn host_sim::sim::RunSink| {
        let law = host_sim::build_law(&s, ControllerKind::Paper, Precision::F64)?;
        let opts = host_sim::sim::RunOptions {
            sink: Some(sink),
            sink_every: 1,
            // The figures' rows are the writer's to keep (`trace::figure_rows`).
            keep_rows: Some(1),
            stop: None,
            end_on_fault: false,
        };
        host_sim::sim::run(
            &s,
            law,
            ControllerKind::Paper,
            Precision::F64,
            &mut |_| {},
            opts,
        )
        .map(|r| r.figures.rows())
    };
    // The streamed run through the writer's thread, with the frames or without.
    let through_writer = |frames: bool| {
        let mut csv = Csv(
            host_sim::trace::CsvStream::spawn(std::io::sink(), &layout, Some(1), Some(s.steps()))
                .map_err(|e| host_sim::Error::io("sink", e))?,
            frames,
        );
        let rows = streamed(&mut csv);
        // Until the last row is formatted and the last frame counted: the thread's time counts.
        black_box(csv.0.finish().map_err(|e| host_sim::Error::io("sink", e))?);
        rows
    };
    g.bench_function("f64_streamed", |b| b.iter(|| through_writer(true)));
    g.bench_function("f64_noop_sink", |b| b.iter(|| streamed(&mut Noop(false))));
    // The bus tap's cost: every frame handed to the sink too.
    g.bench_function("f64_noop_sink_frames", |b| {
        b.iter(|| streamed(&mut Noop(true)))
    });
    // The rows alone to the writer's thread: what handing them to the other core costs.
    g.bench_function("f64_streamed_rows_only", |b| {
        b.iter(|| through_writer(false))
    });
    // The writer's side alone: the paper run's 20,000 rows formatted (the thread that
    // `f64_streamed` feeds must keep up with the run).
    let trace = host_sim::simulate(&s, ControllerKind::Paper, Precision::F64, &mut |_| {})
        .map(|r| r.trace)
        .unwrap_or_else(|_| host_sim::trace::Trace::new(2, 2, 0));
    g.bench_function("csv_format_only", |b| {
        b.iter(|| {
            let mut w = host_sim::trace::CsvWriter::new(std::io::sink(), trace.names())?;
            for r in trace.iter_rows() {
                w.row(r)?;
            }
            w.finish().map(|_| ())
        })
    });
    g.finish();
}

criterion_group!(benches, bench_step, bench_plant, bench_scenario);
criterion_main!(benches);
