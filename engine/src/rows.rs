//! Telemetry rows as the control path hands them to the recorder: blocks
//! of consecutive rows taken from a pre-allocated [`RowPool`] and handed
//! back once written, so the control loop neither allocates nor wakes the
//! recorder on every row, and the message ([`RecordMsg`]) that carries rows
//! and events to the recorder thread.

use crossbeam::channel::{bounded, Receiver, Sender};

use crate::capacity::{MAX_CHANNELS, MAX_DEVICES};
use crate::event::Event;

/// Widest telemetry row.
pub const ROW_MAX: usize = MAX_DEVICES * MAX_CHANNELS;
/// Session time one [`RowBlock`] covers at most in real time, s; in virtual
/// time a block is also handed over once it covers this much session time
/// and this much wall time has passed since the last one.
pub const BLOCK_S: f64 = 0.25;
/// Session time one [`RowBlock`] covers at most in virtual time, s: a dry-run
/// passes it in milliseconds, and fewer, larger blocks mean fewer wake-ups
/// of the recorder thread.
pub const VIRTUAL_BLOCK_S: f64 = 10.0;
/// Largest row block, bytes of values (wide rows at the full control rate
/// get blocks shorter than [`VIRTUAL_BLOCK_S`]).
pub const MAX_BLOCK_BYTES: usize = 1 << 20;

/// Consecutive telemetry rows of one session, `width` values per row.
#[derive(Debug, Clone)]
pub struct RowBlock {
    width: usize,
    capacity: usize,
    t: Vec<f64>,
    values: Vec<f64>,
}

impl RowBlock {
    /// An empty block for `capacity` rows of `width` values (allocates).
    pub fn new(width: usize, capacity: usize) -> Box<RowBlock> {
        let capacity = capacity.max(1);
        let mut b = Box::new(RowBlock {
            width,
            capacity,
            t: Vec::with_capacity(capacity),
            values: Vec::with_capacity(capacity * width),
        });
        // Touched once here, so that filling it on the control thread
        // takes no page fault (with memory locked as it is touched).
        b.t.resize(capacity, 0.0);
        b.values.resize(capacity * width, 0.0);
        b.clear();
        b
    }

    /// Append one row made of `parts` laid end to end (one per device),
    /// `width` values in all. Never reallocates: the caller hands the block
    /// over once [`RowBlock::is_full`].
    pub fn push<'a>(&mut self, t: f64, parts: impl IntoIterator<Item = &'a [f64]>) {
        debug_assert!(!self.is_full());
        let start = self.values.len();
        for p in parts {
            self.values.extend_from_slice(p);
        }
        debug_assert_eq!(self.values.len() - start, self.width, "row width");
        self.t.push(t);
    }

    /// Rows held.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// No rows held.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The block holds `capacity` rows.
    pub fn is_full(&self) -> bool {
        self.t.len() >= self.capacity
    }

    /// Time of the first row.
    pub fn first_t(&self) -> Option<f64> {
        self.t.first().copied()
    }

    /// The rows: time and values.
    pub fn rows(&self) -> impl Iterator<Item = (f64, &[f64])> {
        self.t
            .iter()
            .copied()
            .zip(self.values.chunks_exact(self.width.max(1)))
    }

    /// Forget the rows, keep the memory.
    pub fn clear(&mut self) {
        self.t.clear();
        self.values.clear();
    }
}

/// Row blocks allocated when a session starts and recycled by the recorder.
#[derive(Debug)]
pub struct RowPool {
    free_tx: Sender<Box<RowBlock>>,
    free_rx: Receiver<Box<RowBlock>>,
    width: usize,
    rows_per_block: usize,
}

impl RowPool {
    /// `blocks` empty blocks of `rows_per_block` rows of `width` values.
    pub fn new(width: usize, rows_per_block: usize, blocks: usize) -> RowPool {
        let (free_tx, free_rx) = bounded(blocks.max(1));
        for _ in 0..blocks.max(1) {
            let _ = free_tx.try_send(RowBlock::new(width, rows_per_block));
        }
        RowPool {
            free_tx,
            free_rx,
            width,
            rows_per_block,
        }
    }

    /// Rows per block for telemetry at `rows_per_s`, covering `block_s` of
    /// session time ([`BLOCK_S`] in real time, [`VIRTUAL_BLOCK_S`] in virtual time).
    pub fn rows_for(rows_per_s: f64, block_s: f64) -> usize {
        (rows_per_s * block_s).floor().max(1.0) as usize
    }

    /// [`RowPool::rows_for`], with rows of `width` values kept within
    /// [`MAX_BLOCK_BYTES`].
    pub fn rows_within(rows_per_s: f64, block_s: f64, width: usize) -> usize {
        let most = MAX_BLOCK_BYTES / (8 * (width + 1));
        Self::rows_for(rows_per_s, block_s).min(most.max(1))
    }

    /// Where the recorder hands written blocks back.
    pub fn recycler(&self) -> Sender<Box<RowBlock>> {
        self.free_tx.clone()
    }

    /// A free block. With `may_allocate` (virtual time) a new one is made when
    /// none is free; in real time `None` means the rows must be dropped.
    pub fn take(&self, may_allocate: bool) -> Option<Box<RowBlock>> {
        match self.free_rx.try_recv() {
            Ok(mut b) => {
                b.clear();
                Some(b)
            }
            Err(_) if may_allocate => Some(RowBlock::new(self.width, self.rows_per_block)),
            Err(_) => None,
        }
    }
}

/// A message to the recorder thread.
#[derive(Debug)]
pub enum RecordMsg {
    /// Telemetry rows, in column order; the block goes back to its pool once written.
    Rows(Box<RowBlock>),
    /// One event.
    Event(Event),
    /// Close the files; the thread returns.
    Finish,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_blocks_cover_their_time_within_a_byte_bound() {
        // The knee at 100 Hz: 10 s of rows.
        assert_eq!(RowPool::rows_within(100.0, VIRTUAL_BLOCK_S, 13), 1000);
        // Four wide devices at 1 kHz: the byte bound, about 1 s.
        let rows = RowPool::rows_within(1000.0, VIRTUAL_BLOCK_S, 128);
        assert_eq!(rows, MAX_BLOCK_BYTES / (8 * 129));
        assert!(rows * 8 * 129 <= MAX_BLOCK_BYTES);
        // Real time: a quarter of a second.
        assert_eq!(RowPool::rows_within(100.0, BLOCK_S, 13), 25);
    }
}
