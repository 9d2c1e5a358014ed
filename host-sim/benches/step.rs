//! Benchmarks: one control step (f32, f64; grid and explicit centres), one plant period (fast
//! motion, and the paper's), and the whole paper scenario. Run with `cargo bench -p host-sim`.
#![allow(clippy::expect_used)] // a benchmark set-up that fails should stop loudly

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use ctrl::{AnyBasis, CentresBasis, Config, Controller, GridBasis, Real, Reference};
use host_sim::{ControllerKind, Precision, Scenario};
use manipulator::{Drive, Dynamics, Plant, PlantState, TwoLinkArm};

mod common;
use common::Noop;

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
    // The torques above spin the frictionless arm up: 80 % of its periods run faster than
    // 10 rad/s, where the host's plant takes its fallback. The paper's motion is this one:
    // the reference's q_d (under 1 rad/s) tracked by PD with gravity compensation.
    let reference = Reference::paper();
    let arm = TwoLinkArm::<f64>::paper();
    let start = PlantState {
        q_rad: [0.0, 2.0],
        q_dot_rad_s: [0.0, 0.0],
    };
    let mut p = Plant::new(arm, start, [[d(), d()], [d(), d()]], 10);
    let mut t_s = 0.0f64;
    c.bench_function("plant_period_tracking", |b| {
        b.iter(|| {
            t_s += 1e-3;
            let r = reference.sample::<f64>(t_s);
            let x = p.state();
            let g = arm.gravity(&x.q_rad);
            let tau: [f64; 2] = core::array::from_fn(|i| {
                g[i] + 100.0 * (r.q_rad[i] - x.q_rad[i])
                    + 20.0 * (r.q_dot_rad_s[i] - x.q_dot_rad_s[i])
            });
            let split = tau.map(|t| [0.5 * t, 0.5 * t]);
            black_box(p.step(0.0, &split, 1e-3))
        })
    });
}

fn bench_scenario(c: &mut Criterion) {
    let s = Scenario::paper();
    let mut g = c.benchmark_group("paper_scenario_20s");
    g.sample_size(10);
    for (name, p) in [("f64", Precision::F64), ("f32", Precision::F32)] {
        g.bench_function(name, |b| b.iter(|| common::in_memory(&s, p)));
    }
    // As `host-sim run` streams it (`common`), with the frames or without.
    let told = Some(s.steps());
    let through_writer = |frames: bool| common::through_writer(&s, frames, told);
    let streamed = |sink: &mut dyn host_sim::sim::RunSink| common::streamed(&s, sink);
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
