//! Replay I/O off the navigation thread: the IMU log is parsed ahead in a thread of its own and the
//! solution is formatted and written behind in another, both joined to the replay by bounded channels
//! of batches. The engine still sees every record in file order and the writer every solution in
//! engine order, so the output is byte for byte the single-threaded one (tests/cli.rs checks it);
//! what changes is that parsing, filtering and formatting overlap on a machine with more than one
//! core. `navfuse replay --single-thread` keeps everything on one thread. `navfuse post` writes its
//! outputs (and its scratch copy of the solutions) through [`WriteBehind`] with sinks of its own.

use navfuse::nav::Solution;
use navfuse::sensors::logs::write_solution_row;
use std::io::Write;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

/// Items per batch: a channel operation per 512 rows costs nothing next to the rows.
const BATCH: usize = 512;
/// Batches in flight per channel: bounded memory (a few hundred kB of rows) whatever the speeds.
const DEPTH: usize = 4;

/// An iterator whose items are produced by `it` on a thread of its own, `BATCH` at a time.
pub struct ReadAhead<T> {
    rx: Receiver<Vec<T>>,
    buf: std::vec::IntoIter<T>,
    handle: Option<JoinHandle<()>>,
}

pub fn read_ahead<I>(it: I) -> ReadAhead<I::Item>
where
    I: Iterator + Send + 'static,
    I::Item: Send + 'static,
{
    let (tx, rx) = sync_channel::<Vec<I::Item>>(DEPTH);
    let handle = std::thread::spawn(move || {
        let mut batch = Vec::with_capacity(BATCH);
        for x in it {
            batch.push(x);
            if batch.len() == BATCH {
                // The replay stopped early (an error): nothing more is wanted.
                if tx
                    .send(std::mem::replace(&mut batch, Vec::with_capacity(BATCH)))
                    .is_err()
                {
                    return;
                }
            }
        }
        if !batch.is_empty() {
            let _ = tx.send(batch);
        }
    });
    ReadAhead {
        rx,
        buf: Vec::new().into_iter(),
        handle: Some(handle),
    }
}

impl<T> Iterator for ReadAhead<T> {
    type Item = T;
    fn next(&mut self) -> Option<T> {
        loop {
            if let Some(x) = self.buf.next() {
                return Some(x);
            }
            match self.rx.recv() {
                Ok(b) => self.buf = b.into_iter(),
                Err(_) => {
                    // The producer is done; a panic in it (a bug, not bad input: rows with errors
                    // are items) is passed on rather than read as the end of the file.
                    if let Some(h) = self.handle.take() {
                        if let Err(p) = h.join() {
                            std::panic::resume_unwind(p);
                        }
                    }
                    return None;
                }
            }
        }
    }
}

/// What a [`WriteBehind`] thread does with each solution.
pub trait Sink: Send + 'static {
    fn put(&mut self, s: &Solution) -> std::io::Result<()>;
    /// After the last solution.
    fn finish(&mut self) -> std::io::Result<()>;
}

/// One solution CSV row per solution (`write_solution_row`).
struct CsvSink<W> {
    w: W,
    calib: bool,
}

impl<W: Write + Send + 'static> Sink for CsvSink<W> {
    fn put(&mut self, s: &Solution) -> std::io::Result<()> {
        write_solution_row(&mut self.w, s, self.calib)
    }
    fn finish(&mut self) -> std::io::Result<()> {
        self.w.flush()
    }
}

/// Hands solutions to a [`Sink`] on a thread of its own; it stops at its first error, which
/// [`WriteBehind::finish`] returns.
pub struct WriteBehind {
    tx: Option<SyncSender<Vec<Solution>>>,
    batch: Vec<Solution>,
    handle: Option<JoinHandle<std::io::Result<()>>>,
}

impl WriteBehind {
    /// `w` gets one row per solution pushed (`write_solution_row`), then is flushed.
    pub fn new<W: Write + Send + 'static>(w: W, calib: bool) -> Self {
        Self::with(CsvSink { w, calib })
    }

    pub fn with<S: Sink>(mut sink: S) -> Self {
        let (tx, rx) = sync_channel::<Vec<Solution>>(DEPTH);
        let handle = std::thread::spawn(move || -> std::io::Result<()> {
            for b in rx {
                for s in &b {
                    sink.put(s)?;
                }
            }
            sink.finish()
        });
        WriteBehind {
            tx: Some(tx),
            batch: Vec::with_capacity(BATCH),
            handle: Some(handle),
        }
    }

    pub fn push(&mut self, s: &Solution) {
        self.batch.push(*s);
        if self.batch.len() == BATCH {
            self.send();
        }
    }

    fn send(&mut self) {
        let b = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
        // A failed send means the writer stopped on an error, which `finish` returns.
        if let Some(tx) = &self.tx {
            if tx.send(b).is_err() {
                self.tx = None;
            }
        }
    }

    /// Writes what is left and returns the first write error.
    pub fn finish(mut self) -> std::io::Result<()> {
        if !self.batch.is_empty() {
            self.send();
        }
        self.tx = None;
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            Some(Err(p)) => std::panic::resume_unwind(p),
            None => Ok(()),
        }
    }
}
