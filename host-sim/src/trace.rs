//! The per-period trace: a flat, row-major table of f64 with named columns, written as CSV.
//!
//! Columns: `t_s`, then per joint i (from 1) `q{i}_rad`, `qd{i}_rad` (the reference q_d),
//! `e{i}_rad`, `xi_lo{i}_rad`, `xi_hi{i}_rad`, `tau_cmd{i}_nm` (the command v_i sent to the
//! drives), `tau_joint{i}_nm` (the torque the joint got), `h_hat{i}`, `lambda_hat{i}`,
//! `w_norm{i}`, then per drive `drive{i}_{j}_nm` (what it delivered), then per drive
//! `cmd{i}_{j}_nm` (what the cycle sent it: the law's command, its share when re-allocating, the
//! probe while isolated, zero out of control), then per drive `flag{i}_{j}` (its torque
//! monitor: 0 following its commands, 1 idle, 2 frozen, 3 stuck, 4 loss of effectiveness, 5 hidden (found by the joint check); NaN
//! where the cycle is not in this process).

use std::io::{self, Write};

use seam::RawFrame;

use crate::batched::{Batch, Lane};
use crate::bus_load::ExactBits;

/// Per-joint columns, in order, after `t_s`.
pub const JOINT_COLUMNS: [&str; 10] = [
    "q",
    "qd",
    "e",
    "xi_lo",
    "xi_hi",
    "tau_cmd",
    "tau_joint",
    "h_hat",
    "lambda_hat",
    "w_norm",
];

/// A trace being filled or read.
#[derive(Debug, Clone)]
pub struct Trace {
    joints: usize,
    drives: usize,
    names: Vec<String>,
    data: Vec<f64>,
}

/// Column index helpers for one joint (0-based).
#[derive(Debug, Clone, Copy)]
pub struct JointCols {
    base: usize,
}

impl JointCols {
    /// q_i.
    pub fn q(self) -> usize {
        self.base
    }
    /// q_d,i.
    pub fn qd(self) -> usize {
        self.base + 1
    }
    /// e_i.
    pub fn e(self) -> usize {
        self.base + 2
    }
    /// xi_1,i.
    pub fn lo(self) -> usize {
        self.base + 3
    }
    /// xi_2,i.
    pub fn hi(self) -> usize {
        self.base + 4
    }
    /// v_i.
    pub fn cmd(self) -> usize {
        self.base + 5
    }
    /// joint torque.
    pub fn joint(self) -> usize {
        self.base + 6
    }
    /// h_hat_i.
    pub fn h_hat(self) -> usize {
        self.base + 7
    }
    /// lambda_hat_i.
    pub fn lambda_hat(self) -> usize {
        self.base + 8
    }
    /// |W_hat_i|.
    pub fn w_norm(self) -> usize {
        self.base + 9
    }
}

/// A row being appended; `push`/`extend_from_slice` write its cells in column order.
pub type RowWriter<'a> = &'a mut Vec<f64>;

impl Trace {
    /// An empty trace for `joints` x `drives`, with room for `rows`.
    pub fn new(joints: usize, drives: usize, rows: usize) -> Self {
        let mut names = vec!["t_s".to_string()];
        for i in 1..=joints {
            for c in JOINT_COLUMNS {
                let unit = match c {
                    "q" | "qd" | "e" | "xi_lo" | "xi_hi" => "_rad",
                    "tau_cmd" | "tau_joint" => "_nm",
                    _ => "",
                };
                names.push(format!("{c}{i}{unit}"));
            }
        }
        for c in ["drive", "cmd", "flag"] {
            let unit = if c == "flag" { "" } else { "_nm" };
            for i in 1..=joints {
                for j in 1..=drives {
                    names.push(format!("{c}{i}_{j}{unit}"));
                }
            }
        }
        let width = names.len();
        Self {
            joints,
            drives,
            names,
            // Room is a hint: never more than a 20 s run's worth up front.
            data: Vec::with_capacity(rows.min(PLOT_ROWS).saturating_mul(width)),
        }
    }

    /// Empties the trace (keeps its room).
    pub fn clear(&mut self) {
        self.data.clear();
    }

    /// Appends a row of exactly `width()` cells (a shorter or longer one is ignored).
    pub fn push(&mut self, cells: &[f64]) {
        if cells.len() == self.width() {
            self.data.extend_from_slice(cells);
        }
    }

    /// Column names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Number of columns.
    pub fn width(&self) -> usize {
        self.names.len()
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.data.len() / self.width()
    }

    /// Joints.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// Drives per joint.
    pub fn drives(&self) -> usize {
        self.drives
    }

    /// Starts a new row; the caller must write exactly `width()` cells.
    pub fn push_row(&mut self) -> RowWriter<'_> {
        &mut self.data
    }

    /// Columns of joint `i` (0-based).
    pub fn joint(&self, i: usize) -> JointCols {
        JointCols {
            base: 1 + i * JOINT_COLUMNS.len(),
        }
    }

    /// Column of drive `j` of joint `i` (0-based).
    pub fn drive_col(&self, i: usize, j: usize) -> usize {
        1 + self.joints * JOINT_COLUMNS.len() + i * self.drives + j
    }

    /// Column of what the cycle sent drive j of joint i (0-based), Nm.
    pub fn cmd_col(&self, i: usize, j: usize) -> usize {
        self.drive_col(i, j) + self.joints * self.drives
    }

    /// Column of drive j of joint i's (0-based) torque-monitor state (see the module's doc).
    pub fn flag_col(&self, i: usize, j: usize) -> usize {
        self.drive_col(i, j) + 2 * self.joints * self.drives
    }

    /// Row `r`.
    pub fn row(&self, r: usize) -> &[f64] {
        let w = self.width();
        self.data.get(r * w..(r + 1) * w).unwrap_or(&[])
    }

    /// All rows.
    pub fn iter_rows(&self) -> impl Iterator<Item = &[f64]> {
        self.data.chunks_exact(self.width())
    }

    /// One column as a vector.
    pub fn column(&self, c: usize) -> Vec<f64> {
        self.iter_rows().map(|r| r[c]).collect()
    }

    /// Writes the CSV (header, then one line per row; shortest round-trip float formatting).
    ///
    /// # Errors
    /// I/O errors of `w`.
    pub fn write_csv<W: Write>(&self, w: W) -> io::Result<()> {
        let mut csv = CsvWriter::new(w, &self.names)?;
        for row in self.iter_rows() {
            csv.row(row)?;
        }
        csv.finish().map(|_| ())
    }
}

/// The CSV written on a thread of its own ([`crate::batched::Batched`]): the run hands over
/// rows in batches of 1,000 (a copy; smaller ones at the end of a stream told its length, see
/// [`TAIL_ROWS`]), the thread formats and writes them, so formatting (0.5-1.5 us a row) runs on
/// the other core instead of in the simulation loop. The same thread counts the exact bits of
/// the CAN frames handed to it ([`CsvStream::frames`]): one helper thread busy beside the loop
/// on two cores rather than two (with a third busy thread the streamed paper run took 38 %
/// longer than the run in memory, and varied most; now 2-4 %, `cargo bench --bench paired`).
#[derive(Debug)]
pub struct CsvStream {
    out: crate::batched::Batched<StreamBatch, Streamed>,
    /// Rows still to come (`usize::MAX` if the caller did not say).
    left: usize,
    /// Cells in a row.
    width: usize,
}

/// What the writing thread returns when the run is done.
#[derive(Debug)]
pub struct Streamed {
    /// The exact-stuffing count of the frames it was handed.
    pub bits: ExactBits,
    /// The rows it kept (every `keep_every`-th it was handed, from the first; none if it was
    /// asked to keep none).
    pub kept: Trace,
}

/// Who keeps the figures' rows of a streamed run of `steps` periods whose sink is handed every
/// `trace_every`-th row: `(keep_rows, writer_keeps)`, the simulation's
/// [`crate::sim::RunOptions::keep_rows`] and the writing thread's `keep` of
/// [`CsvStream::spawn`]. The writer keeps them (every `k`-th of the rows it is handed, the same
/// rows the loop would keep) where it is handed them all; else the loop does; without figures
/// nobody does.
#[must_use]
pub fn figure_rows(steps: usize, trace_every: usize, plots: bool) -> (usize, Option<usize>) {
    let every = keep_every(steps, PLOT_ROWS);
    let te = trace_every.max(1);
    match (plots, every.is_multiple_of(te)) {
        (false, _) => (1, None),
        (true, true) => (1, Some(every / te)),
        (true, false) => (PLOT_ROWS, None),
    }
}

/// Every how many periods of a run of `steps` a row is kept (from the first) so that at most
/// `rows` are: for the figures, `rows` is [`PLOT_ROWS`].
#[must_use]
pub fn keep_every(steps: usize, rows: usize) -> usize {
    steps.div_ceil(rows.max(1)).max(1)
}

/// Rows per batch handed to the writing thread.
const BATCH_ROWS: usize = 1000;

/// The fewest rows a batch holds before it goes, but for the last. Where the stream knows how
/// many rows are to come, a batch near the end goes once it holds half as many as are still to
/// come after it: the batches shrink by a third each, down to this, so that at the run's end the
/// writer has only these few rows left to format rather than a whole batch (0.9-1.5 ms on the
/// paper run). A third, not a half: the writer takes about half the loop's time per row
/// (1.1 us against 2.2 us in one measured run), and halving batches left it always one behind.
pub const TAIL_ROWS: usize = 16;

/// How many rows the batch being filled holds before it goes, with `left` rows to come after
/// the one just added.
fn batch_rows(left: usize) -> usize {
    (left / 2).clamp(TAIL_ROWS, BATCH_ROWS)
}

/// Counts a row off `left` (the rows still to come) and returns [`batch_rows`] for it.
fn after_row(left: &mut usize) -> usize {
    *left = left.saturating_sub(1);
    batch_rows(*left)
}

/// Frames per batch handed to the writing thread (the paper run's 1,000 periods carry about
/// 6,000; a batch goes when either lane is full).
const BATCH_FRAMES: usize = 8192;

/// What goes to the writing thread at a time: rows' cells and the frames to count.
#[derive(Debug)]
pub struct StreamBatch {
    cells: Lane<f64>,
    frames: Lane<RawFrame>,
    /// Cells at which it goes ([`batch_rows`]; at most the cells lane's capacity).
    full_at: usize,
}

impl Batch for StreamBatch {
    fn full(&self) -> bool {
        self.cells.items().len() >= self.full_at || self.frames.full()
    }
    fn is_empty(&self) -> bool {
        self.cells.items().is_empty() && self.frames.items().is_empty()
    }
    fn clear(&mut self) {
        self.cells.clear();
        self.frames.clear();
    }
    fn fresh(&self) -> Self {
        Self {
            cells: self.cells.fresh(),
            frames: self.frames.fresh(),
            full_at: self.full_at,
        }
    }
}

impl CsvStream {
    /// Writes the header of `layout`'s columns to `w` and starts the thread writing the rows;
    /// it also keeps every `keep`-th row in memory (from the first; none if `None`): the
    /// figures' rows ([`figure_rows`]: at most [`PLOT_ROWS`]), kept on the writer's core, whose
    /// first touch of fresh pages then costs the simulation nothing. `rows`, if known, is how
    /// many rows it will be handed: the last batches then shrink ([`TAIL_ROWS`]), so that
    /// [`CsvStream::finish`] waits for little more than the last few rows' formatting.
    ///
    /// # Errors
    /// The header cannot be written or the thread cannot be started.
    pub fn spawn<W: Write + Send + 'static>(
        w: W,
        layout: &Trace,
        keep: Option<usize>,
        rows: Option<usize>,
    ) -> io::Result<Self> {
        let names = layout.names();
        let width = names.len().max(1);
        let csv = CsvWriter::new(w, names)?;
        let kept = Trace::new(
            layout.joints(),
            layout.drives(),
            if keep.is_some() { PLOT_ROWS } else { 0 },
        );
        let mut seen = 0usize;
        let left = rows.unwrap_or(usize::MAX);
        let batch = StreamBatch {
            cells: Lane::new(BATCH_ROWS * width),
            // The wire's frames come in runs of up to its length.
            frames: Lane::with_slack(BATCH_FRAMES, crate::sim::WIRE_FRAMES),
            full_at: batch_rows(left) * width,
        };
        crate::batched::Batched::spawn(
            "the trace writer",
            "trace-csv",
            batch,
            (csv, ExactBits::default(), kept),
            move |(csv, bits, kept), b: &StreamBatch| {
                bits.count(b.frames.items());
                b.cells.items().chunks_exact(width).try_for_each(|row| {
                    if keep.is_some_and(|k| seen.is_multiple_of(k)) {
                        kept.push(row);
                    }
                    seen += 1;
                    csv.row(row)
                })
            },
            |(csv, bits, kept)| csv.finish().map(|_| Streamed { bits, kept }),
        )
        .map(|out| Self { out, left, width })
    }

    /// Queues one row.
    ///
    /// # Errors
    /// The writing thread stopped (its error comes from [`CsvStream::finish`]).
    #[inline]
    pub fn row(&mut self, cells: &[f64]) -> io::Result<()> {
        let full_at = after_row(&mut self.left) * self.width;
        self.out.fill(|b| {
            b.cells.extend(cells);
            b.full_at = full_at;
        })
    }

    /// Queues CAN frames for the exact bus-load count.
    ///
    /// # Errors
    /// The writing thread stopped (its error comes from [`CsvStream::finish`]).
    #[inline]
    pub fn frames(&mut self, frames: &[RawFrame]) -> io::Result<()> {
        self.out.fill(|b| b.frames.extend(frames))
    }

    /// Writes what is queued, flushes, and returns the frames' exact count and the rows kept,
    /// or the thread's first error.
    ///
    /// # Errors
    /// The writer's I/O error.
    pub fn finish(self) -> io::Result<Streamed> {
        self.out.finish()
    }
}

/// The most rows kept in memory for the figures: a 20 s run at 1 kHz whole; a longer run is
/// decimated to this many (every k-th row) while every row goes to the file and the summary.
pub const PLOT_ROWS: usize = 20_000;

/// The trace as CSV, one row at a time.
pub struct CsvWriter<W: Write> {
    w: W,
    buf: zmij::Buffer,
    line: Vec<u8>,
}

impl<W: Write> core::fmt::Debug for CsvWriter<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CsvWriter").finish_non_exhaustive()
    }
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header line of `names`.
    ///
    /// # Errors
    /// I/O errors of `w`.
    pub fn new(mut w: W, names: &[String]) -> io::Result<Self> {
        writeln!(w, "{}", names.join(","))?;
        Ok(Self {
            w,
            buf: zmij::Buffer::new(),
            line: Vec::with_capacity(names.len() * 24),
        })
    }

    /// Writes one row.
    ///
    /// # Errors
    /// I/O errors of the writer.
    pub fn row(&mut self, row: &[f64]) -> io::Result<()> {
        self.line.clear();
        for (k, v) in row.iter().enumerate() {
            if k > 0 {
                self.line.push(b',');
            }
            if v.is_finite() {
                self.line
                    .extend_from_slice(self.buf.format_finite(*v).as_bytes());
            } else {
                self.line.extend_from_slice(b"nan");
            }
        }
        self.line.push(b'\n');
        self.w.write_all(&self.line)
    }

    /// Flushes and gives the writer back.
    ///
    /// # Errors
    /// I/O errors of the flush.
    pub fn finish(mut self) -> io::Result<W> {
        self.w.flush()?;
        Ok(self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn column_names_follow_the_documented_layout() {
        let t = Trace::new(2, 2, 0);
        let n = t.names();
        assert_eq!(n[0], "t_s");
        assert_eq!(
            &n[1..11],
            [
                "q1_rad",
                "qd1_rad",
                "e1_rad",
                "xi_lo1_rad",
                "xi_hi1_rad",
                "tau_cmd1_nm",
                "tau_joint1_nm",
                "h_hat1",
                "lambda_hat1",
                "w_norm1"
            ]
        );
        assert_eq!(n[11], "q2_rad");
        assert_eq!(
            &n[21..],
            [
                "drive1_1_nm",
                "drive1_2_nm",
                "drive2_1_nm",
                "drive2_2_nm",
                "cmd1_1_nm",
                "cmd1_2_nm",
                "cmd2_1_nm",
                "cmd2_2_nm",
                "flag1_1",
                "flag1_2",
                "flag2_1",
                "flag2_2"
            ]
        );
        assert_eq!(t.drive_col(1, 0), 23);
        assert_eq!((t.cmd_col(1, 0), t.flag_col(1, 1)), (27, 32));
        assert_eq!(t.joint(1).w_norm(), 20);
    }

    /// Rows and frames interleaved, more of each than a batch holds: the file is the direct
    /// writer's to the byte and every frame is counted.
    #[test]
    fn the_threaded_writer_writes_what_the_direct_one_does() {
        let mut t = Trace::new(1, 1, 0);
        for k in 0..2_345 {
            let row: Vec<f64> = (0..t.width()).map(|c| (k * 31 + c) as f64 * 1e-3).collect();
            t.push(&row);
        }
        let mut direct = Vec::new();
        t.write_csv(&mut direct).unwrap();
        let out = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        struct Shared(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);
        impl Write for Shared {
            fn write(&mut self, b: &[u8]) -> io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> io::Result<()> {
                Ok(())
            }
        }
        // Not told how many rows come, told exactly, told too few (every batch past the count
        // is a tail batch) and too many (as an interrupted run is: it hands fewer than told).
        for told in [None, Some(2_345), Some(100), Some(10_000)] {
            out.lock().unwrap().clear();
            let mut s = CsvStream::spawn(Shared(out.clone()), &t, Some(3), told).unwrap();
            let zero = RawFrame::new(0, &[]).unwrap();
            let mut frames = 0u64;
            for r in t.iter_rows() {
                s.row(r).unwrap();
                // A period's frames come in runs (one, or the ring's two).
                s.frames(&[zero; 4]).unwrap();
                s.frames(&[zero; 3]).unwrap();
                frames += 7;
            }
            assert!(frames > 2 * BATCH_FRAMES as u64);
            let done = s.finish().unwrap();
            assert_eq!(
                done.bits,
                ExactBits {
                    frames,
                    bits: 53 * frames
                },
                "told {told:?}"
            );
            assert!(*out.lock().unwrap() == direct, "told {told:?}");
            // Every third row kept, from the first.
            assert_eq!(done.kept.rows(), 2_345usize.div_ceil(3));
            assert!(done.kept.iter_rows().eq(t.iter_rows().step_by(3)));
        }
    }

    /// The rows of each batch [`CsvStream::row`] hands over, for `rows` rows told `told`.
    fn batches(rows: usize, told: usize) -> Vec<usize> {
        let (mut left, mut open, mut sizes) = (told, 0, Vec::new());
        for _ in 0..rows {
            open += 1;
            if open >= after_row(&mut left) {
                sizes.push(open);
                open = 0;
            }
        }
        sizes.extend((open > 0).then_some(open));
        sizes
    }

    /// Told its length, the stream hands over whole batches until the end nears, then batches
    /// that shrink by about a third each down to `TAIL_ROWS`: the paper run's last batch has 3
    /// rows, not 1,000, and the run pays for 11 more hand-overs. Untold, it is whole batches.
    #[test]
    fn the_last_batches_shrink_when_the_stream_knows_its_length() {
        let told = batches(20_000, 20_000);
        assert_eq!(told.iter().sum::<usize>(), 20_000);
        assert!(told.last().is_some_and(|&n| n <= TAIL_ROWS), "{told:?}");
        let whole = told.iter().take_while(|&&n| n == BATCH_ROWS).count();
        assert_eq!(whole, 18, "{told:?}");
        for w in told[whole..].windows(2).filter(|w| w[1] > TAIL_ROWS) {
            // A third smaller or more, but never to less than half: a writer at half the
            // loop's time per row keeps up.
            assert!(w[1] * 3 <= w[0] * 2 + 2 && w[1] * 2 >= w[0] - 1, "{told:?}");
        }
        assert_eq!(told.len(), 31, "{told:?}");
        let untold = batches(20_000, usize::MAX);
        assert_eq!(untold, vec![BATCH_ROWS; 20]);
        // A short run is all tail.
        assert!(batches(40, 40).iter().all(|&n| n <= TAIL_ROWS));
    }

    /// The writer keeps the figures' rows where it is handed them all, and they are the rows
    /// the simulation would have kept: a 1 s paper run, every second row to the writer, ten
    /// rows in one kept.
    #[test]
    fn the_writer_keeps_the_rows_the_loop_would() {
        assert_eq!(figure_rows(20_000, 1, true), (1, Some(1)));
        assert_eq!(figure_rows(80_000, 2, true), (1, Some(2)));
        assert_eq!(figure_rows(80_000, 3, true), (PLOT_ROWS, None));
        assert_eq!(figure_rows(80_000, 1, false), (1, None));

        struct Sink(CsvStream);
        impl crate::sim::RunSink for Sink {
            fn row(&mut self, _: seam::Instant, cells: &[f64]) -> Result<(), crate::Error> {
                self.0.row(cells).map_err(|e| crate::Error::io("test", e))
            }
        }
        let mut s = crate::Scenario::paper();
        s.duration_s = 1.0;
        let layout = Trace::new(2, 2, 0);
        let every = keep_every(s.steps(), 100);
        assert_eq!(every, 10);
        let mut sink = Sink(CsvStream::spawn(io::sink(), &layout, Some(every / 2), None).unwrap());
        let (kind, p) = (crate::ControllerKind::Paper, crate::Precision::F64);
        let opts = crate::sim::RunOptions {
            sink: Some(&mut sink),
            sink_every: 2,
            keep_rows: Some(100),
            stop: None,
            end_on_fault: false,
        };
        let run = crate::sim::run(
            &s,
            crate::build_law(&s, kind, p).unwrap(),
            kind,
            p,
            &mut |_| {},
            opts,
        )
        .unwrap();
        let kept = sink.0.finish().unwrap().kept;
        assert_eq!(run.trace.rows(), 100);
        assert!(kept.iter_rows().eq(run.trace.iter_rows()));
    }

    #[test]
    fn csv_round_trips_the_numbers() {
        let mut t = Trace::new(1, 1, 1);
        let row: Vec<f64> = (0..t.width()).map(|k| k as f64 * 0.1 + 1e-17).collect();
        t.push_row().extend_from_slice(&row);
        let mut out = Vec::new();
        t.write_csv(&mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let line = text.lines().nth(1).unwrap();
        let back: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(back, row);
    }

    /// Every finite f64, whatever its bits, is written as text that reads back to the same bits
    /// (a million patterns from a fixed xorshift, subnormals and both zeros among them).
    #[test]
    fn csv_round_trips_any_bit_pattern() {
        let mut w = CsvWriter::new(Vec::new(), &["x".to_string()]).unwrap();
        let mut x = 0x9E37_79B9_7F4A_7C15_u64;
        let mut values = vec![0.0, -0.0, f64::MIN_POSITIVE, 5e-324, f64::MAX, -f64::MAX];
        while values.len() < 1_000_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let v = f64::from_bits(x);
            if v.is_finite() {
                values.push(v);
            }
        }
        for v in &values {
            w.row(&[*v]).unwrap();
        }
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let back: Vec<u64> = text
            .lines()
            .skip(1)
            .map(|l| l.parse::<f64>().unwrap().to_bits())
            .collect();
        let want: Vec<u64> = values.iter().map(|v| v.to_bits()).collect();
        assert_eq!(back, want);
    }
}
