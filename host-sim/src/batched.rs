//! A worker thread fed in batches, so that what the simulation loop hands over (trace rows,
//! CAN frames) is formatted or counted on the other core. The loop copies items into a batch;
//! a full batch goes over a bounded channel (at most four wait: a slow worker then slows the
//! run, never grows its memory); the worker hands emptied batches back for reuse, since a fresh
//! batch is fresh pages, faulted in one by one (that had cost 6 % of the paper run).

use std::io;
use std::sync::mpsc;

/// Batches that may wait for the worker.
const QUEUED: usize = 4;

/// The worker and the batch being filled.
#[derive(Debug)]
pub struct Batched<T, R> {
    tx: Option<mpsc::SyncSender<Vec<T>>>,
    spare: mpsc::Receiver<Vec<T>>,
    batch: Vec<T>,
    cap: usize,
    /// What the worker is, for errors ("the trace writer").
    what: &'static str,
    worker: Option<std::thread::JoinHandle<io::Result<R>>>,
}

impl<T: Copy + Send + 'static, R: Send + 'static> Batched<T, R> {
    /// Starts the thread `name`, which runs `each` on every batch (of `cap` items, the last
    /// one shorter) with its `state`, and when the last is done returns `end(state)`.
    ///
    /// # Errors
    /// The thread cannot be started.
    pub fn spawn<S: Send + 'static>(
        what: &'static str,
        name: &str,
        cap: usize,
        mut state: S,
        mut each: impl FnMut(&mut S, &[T]) -> io::Result<()> + Send + 'static,
        end: impl FnOnce(S) -> io::Result<R> + Send + 'static,
    ) -> io::Result<Self> {
        let cap = cap.max(1);
        let (tx, rx) = mpsc::sync_channel::<Vec<T>>(QUEUED);
        let (back, spare) = mpsc::sync_channel::<Vec<T>>(QUEUED);
        let worker = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                for mut batch in rx {
                    each(&mut state, &batch)?;
                    batch.clear();
                    let _ = back.try_send(batch);
                }
                end(state)
            })?;
        Ok(Self {
            tx: Some(tx),
            spare,
            batch: Vec::with_capacity(cap),
            cap,
            what,
            worker: Some(worker),
        })
    }

    /// Queues `items`; a full batch goes to the worker.
    ///
    /// # Errors
    /// The worker stopped (its error comes from [`Batched::finish`]).
    #[inline]
    pub fn extend(&mut self, items: &[T]) -> io::Result<()> {
        self.batch.extend_from_slice(items);
        if self.batch.len() >= self.cap {
            self.send()?;
        }
        Ok(())
    }

    fn send(&mut self) -> io::Result<()> {
        let next = self
            .spare
            .try_recv()
            .unwrap_or_else(|_| Vec::with_capacity(self.cap));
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
    /// # Errors
    /// The worker's error, or that it panicked.
    pub fn finish(mut self) -> io::Result<R> {
        let sent = if self.batch.is_empty() {
            Ok(())
        } else {
            self.send()
        };
        self.tx = None;
        let joined = match self.worker.take().map(std::thread::JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(io::Error::other(format!("{} panicked", self.what))),
            None => Err(io::Error::other(format!("{} was not running", self.what))),
        };
        joined.and_then(|r| sent.map(|()| r))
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
            7,
            Vec::new(),
            |seen: &mut Vec<u32>, items: &[u32]| {
                seen.extend_from_slice(items);
                Ok(())
            },
            Ok,
        )
        .unwrap();
        for k in 0..100u32 {
            b.extend(&[k]).unwrap();
        }
        assert_eq!(b.finish().unwrap(), (0..100).collect::<Vec<_>>());
    }

    /// A worker's error stops the hand-over and is what `finish` returns.
    #[test]
    fn a_worker_error_is_returned_by_finish() {
        let mut b = Batched::spawn(
            "the test worker",
            "test",
            1,
            (),
            |(), _: &[u8]| Err(io::Error::other("disk full")),
            |()| Ok(()),
        )
        .unwrap();
        let mut refused = false;
        for _ in 0..100 {
            refused |= b.extend(&[0]).is_err();
        }
        assert!(refused, "the hand-over fails once the worker stopped");
        assert_eq!(b.finish().unwrap_err().to_string(), "disk full");
    }
}
