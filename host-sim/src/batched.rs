//! A worker thread fed in batches, so that what the simulation loop hands over (trace rows,
//! CAN frames) is formatted or counted on the other core. The loop copies items into a batch;
//! a full batch goes over a bounded channel (at most four wait: a slow worker then slows the
//! run, never grows its memory); the worker hands emptied batches back for reuse, since a fresh
//! batch is fresh pages, faulted in one by one (that had cost 6 % of the paper run). At the end
//! the loop waits for the worker awake and takes its result before its thread has ended: on
//! this shared 2-CPU VM a sleeping thread took about 0.2 ms to run again once woken.

use std::io;
use std::sync::mpsc;

/// Batches that may wait for the worker.
const QUEUED: usize = 4;

/// How long [`Batched::finish`] waits awake for the worker's result before it sleeps.
pub const AWAKE: std::time::Duration = std::time::Duration::from_millis(2);

/// What goes to the worker at a time: a vector of items ([`Lane`]) or a struct of several, so
/// that one worker takes several kinds of item (the trace's rows and the bus's frames: two busy
/// threads on two cores rather than three).
pub trait Batch: Send + 'static {
    /// Whether the batch is to go to the worker now.
    fn full(&self) -> bool;
    /// Whether the batch holds nothing.
    fn is_empty(&self) -> bool;
    /// Empties the batch, keeping its memory.
    fn clear(&mut self);
    /// A new empty batch of the same capacity.
    fn fresh(&self) -> Self;
}

/// Items of one kind, full at a fixed count.
#[derive(Debug)]
pub struct Lane<T> {
    items: Vec<T>,
    cap: usize,
    slack: usize,
}

impl<T> Lane<T> {
    /// An empty lane full at `cap` items (at least one).
    #[must_use]
    pub fn new(cap: usize) -> Self {
        Self::with_slack(cap, 0)
    }

    /// An empty lane full at `cap` items, with room for `slack` more: a last
    /// [`Lane::extend`] of up to `slack + 1` items that passes `cap` does not reallocate.
    #[must_use]
    pub fn with_slack(cap: usize, slack: usize) -> Self {
        let cap = cap.max(1);
        Self {
            items: Vec::with_capacity(cap + slack),
            cap,
            slack,
        }
    }

    /// The items.
    #[must_use]
    pub fn items(&self) -> &[T] {
        &self.items
    }

    /// Appends `items`.
    #[inline]
    pub fn extend(&mut self, items: &[T])
    where
        T: Copy,
    {
        self.items.extend_from_slice(items);
    }

    /// Whether it holds `cap` items or more.
    #[must_use]
    #[inline]
    pub fn full(&self) -> bool {
        self.items.len() >= self.cap
    }
}

impl<T: Send + 'static> Batch for Lane<T> {
    fn full(&self) -> bool {
        Lane::full(self)
    }
    fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
    fn clear(&mut self) {
        self.items.clear();
    }
    fn fresh(&self) -> Self {
        Self::with_slack(self.cap, self.slack)
    }
}

/// The worker and the batch being filled.
#[derive(Debug)]
pub struct Batched<B, R> {
    tx: Option<mpsc::SyncSender<B>>,
    spare: mpsc::Receiver<B>,
    batch: B,
    /// What the worker is, for errors ("the trace writer").
    what: &'static str,
    /// What the worker returned: sent before its thread ends (see [`Batched::finish`]); the
    /// thread itself is not joined.
    done: mpsc::Receiver<io::Result<R>>,
}

impl<B: Batch, R: Send + 'static> Batched<B, R> {
    /// Starts the thread `name`, which runs `each` on every batch (the first as `batch` comes,
    /// the others made by [`Batch::fresh`]; the last may not be full) with its `state`, and when
    /// the last is done returns `end(state)`.
    ///
    /// # Errors
    /// The thread cannot be started.
    pub fn spawn<S: Send + 'static>(
        what: &'static str,
        name: &str,
        batch: B,
        mut state: S,
        mut each: impl FnMut(&mut S, &B) -> io::Result<()> + Send + 'static,
        end: impl FnOnce(S) -> io::Result<R> + Send + 'static,
    ) -> io::Result<Self> {
        let (tx, rx) = mpsc::sync_channel::<B>(QUEUED);
        let (back, spare) = mpsc::sync_channel::<B>(QUEUED);
        let (result, done) = mpsc::sync_channel::<io::Result<R>>(1);
        // Detached: what it returns comes over `done`.
        std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                let work = || {
                    for mut batch in rx {
                        each(&mut state, &batch)?;
                        batch.clear();
                        let _ = back.try_send(batch);
                    }
                    end(state)
                };
                // A panic drops `result` unsent, which `finish` reports.
                let _ = result.send(work());
            })?;
        Ok(Self {
            tx: Some(tx),
            spare,
            batch,
            what,
            done,
        })
    }

    /// Lets `fill` add to the batch being filled; a full batch then goes to the worker.
    ///
    /// # Errors
    /// The worker stopped (its error comes from [`Batched::finish`]).
    #[inline]
    pub fn fill(&mut self, fill: impl FnOnce(&mut B)) -> io::Result<()> {
        fill(&mut self.batch);
        if self.batch.full() {
            self.send()?;
        }
        Ok(())
    }

    fn send(&mut self) -> io::Result<()> {
        let next = self.spare.try_recv().unwrap_or_else(|_| self.batch.fresh());
        let full = std::mem::replace(&mut self.batch, next);
        match &self.tx {
            Some(tx) if tx.send(full).is_ok() => Ok(()),
            // The worker stopped on an error: `finish` says which.
            _ => Err(io::Error::other(format!("{} stopped", self.what))),
        }
    }

    /// Hands over what is queued, waits for the worker and returns what it returned, or its
    /// first error.
    ///
    /// It waits awake for the first [`AWAKE`], then asleep: at the end of a stream that told
    /// its length the worker has only a few rows left, and a thread woken from sleep on this
    /// machine's shared 2-CPU VM took about 0.2 ms to run again. It takes the worker's result
    /// from a channel rather than from `join`, which would wait for the thread's exit as well,
    /// and leaves the thread to end on its own.
    ///
    /// # Errors
    /// The worker's error, or that it panicked.
    pub fn finish(mut self) -> io::Result<R> {
        let sent = if self.batch.is_empty() {
            Ok(())
        } else {
            self.send()
        };
        self.tx = None;
        let start = std::time::Instant::now();
        let result = loop {
            match self.done.try_recv() {
                Ok(r) => break Some(r),
                Err(mpsc::TryRecvError::Disconnected) => break None,
                Err(mpsc::TryRecvError::Empty) if start.elapsed() < AWAKE => {
                    std::hint::spin_loop();
                }
                Err(mpsc::TryRecvError::Empty) => break self.done.recv().ok(),
            }
        };
        let r = result.unwrap_or_else(|| Err(io::Error::other(format!("{} panicked", self.what))));
        r.and_then(|r| sent.map(|()| r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every item reaches the worker, in order, across full batches and a short last one.
    #[test]
    fn the_worker_sees_every_item_in_order() {
        let mut b = Batched::spawn(
            "the test worker",
            "test",
            Lane::new(7),
            Vec::new(),
            |seen: &mut Vec<u32>, lane: &Lane<u32>| {
                seen.extend_from_slice(lane.items());
                Ok(())
            },
            Ok,
        )
        .unwrap();
        for k in 0..100u32 {
            b.fill(|l| l.extend(&[k])).unwrap();
        }
        assert_eq!(b.finish().unwrap(), (0..100).collect::<Vec<_>>());
    }

    /// A worker's error stops the hand-over and is what `finish` returns.
    #[test]
    fn a_worker_error_is_returned_by_finish() {
        let mut b = Batched::spawn(
            "the test worker",
            "test",
            Lane::new(1),
            (),
            |(), _: &Lane<u8>| Err(io::Error::other("disk full")),
            |()| Ok(()),
        )
        .unwrap();
        let mut refused = false;
        for _ in 0..100 {
            refused |= b.fill(|l| l.extend(&[0])).is_err();
        }
        assert!(refused, "the hand-over fails once the worker stopped");
        assert_eq!(b.finish().unwrap_err().to_string(), "disk full");
    }

    /// A worker that panics is reported by `finish`, whether it panics on a batch or at the end.
    #[test]
    fn a_worker_panic_is_an_error_of_finish() {
        let mut b = Batched::spawn(
            "the test worker",
            "test",
            Lane::new(1),
            (),
            |(), l: &Lane<u8>| {
                assert!(l.items() != [7], "seven");
                Ok(())
            },
            |()| Ok(()),
        )
        .unwrap();
        let _ = b.fill(|l| l.extend(&[7]));
        assert_eq!(
            b.finish().unwrap_err().to_string(),
            "the test worker panicked"
        );
        let b = Batched::spawn(
            "the test worker",
            "test",
            Lane::<u8>::new(1),
            (),
            |(), _| Ok(()),
            |()| -> io::Result<()> { panic!("at the end") },
        )
        .unwrap();
        assert_eq!(
            b.finish().unwrap_err().to_string(),
            "the test worker panicked"
        );
    }
}
