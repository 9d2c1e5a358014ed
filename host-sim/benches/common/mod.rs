//! The streamed paper run as `host-sim run` streams it, shared by the `step` (criterion) and
//! `paired` benchmarks.

use std::hint::black_box;

use host_sim::sim::RunSink;
use host_sim::{ControllerKind, Precision, Scenario};

/// Rows made, or why the run failed.
pub type Rows = Result<usize, host_sim::Error>;

/// Every row handed to the CSV writer's thread as it is made (into a sink, so that the disk
/// does not enter the figure), every frame too if `.1`, for the exact-stuffing count.
pub struct Csv(pub host_sim::trace::CsvStream, pub bool);

impl RunSink for Csv {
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

/// A sink that keeps nothing, taking the frames too if `.0`: what handing rows (and frames)
/// over costs without the writer.
pub struct Noop(pub bool);

impl RunSink for Noop {
    fn row(&mut self, _now: seam::Instant, cells: &[f64]) -> Result<(), host_sim::Error> {
        black_box(cells);
        Ok(())
    }
    fn wants_frames(&self) -> bool {
        self.0
    }
    fn frames(&mut self, _now: seam::Instant, _from_drives: bool, f: &[seam::RawFrame]) {
        black_box(f);
    }
}

/// The paper run with the trace in memory, no sink.
pub fn in_memory(s: &Scenario, p: Precision) -> Rows {
    host_sim::simulate(s, ControllerKind::Paper, p, &mut |_| {}).map(|r| r.trace.rows())
}

/// The paper run in f64 with every row to `sink`; the figures' rows are the sink's to keep
/// (`trace::figure_rows`).
pub fn streamed(s: &Scenario, sink: &mut dyn RunSink) -> Rows {
    let law = host_sim::build_law(s, ControllerKind::Paper, Precision::F64)?;
    let opts = host_sim::sim::RunOptions {
        sink: Some(sink),
        sink_every: 1,
        keep_rows: Some(1),
        stop: None,
        end_on_fault: false,
    };
    host_sim::sim::run(
        s,
        law,
        ControllerKind::Paper,
        Precision::F64,
        &mut |_| {},
        opts,
    )
    .map(|r| r.figures.rows())
}

/// The streamed run through the writer's thread, with the frames or without, the stream told
/// `rows` (as `host-sim run` tells it) or not; timed until the last row is formatted and the
/// last frame counted.
pub fn through_writer(s: &Scenario, frames: bool, rows: Option<usize>) -> Rows {
    let layout = host_sim::trace::Trace::new(2, 2, 0);
    let mut csv = Csv(
        host_sim::trace::CsvStream::spawn(std::io::sink(), &layout, Some(1), rows)
            .map_err(|e| host_sim::Error::io("sink", e))?,
        frames,
    );
    let made = streamed(s, &mut csv)?;
    black_box(csv.0.finish().map_err(|e| host_sim::Error::io("sink", e))?);
    Ok(made)
}
