//! One restart interval (a frame without restart markers) decoded on several threads at once.
//!
//! The entropy-coded bits cannot be cut where a block starts without decoding all that comes
//! before. But Huffman-coded JPEG data resynchronises: a decoder started at an arbitrary bit, as
//! if an MCU began there, decodes garbage for a while and then falls into step with the true
//! decode, at the same bit in the same place of an MCU, after which the two decode alike. So the
//! interval is cut into equal pieces and each piece after the first is decoded from its start on
//! its own thread, as a guess. Each thread notes where it believes every MCU starts (the bit, the
//! blocks so far, its DC predictors), and the thread before it, once past that piece's start,
//! stops at the first MCU start of its own that the guess shares: from there on the guess is the
//! true decode, its blocks only misnumbered and its DC predictors off by a constant, both of which
//! the meeting tells. (Weißenberger and Schmidt, "Massively Parallel Huffman Decoding on GPUs",
//! ICPP 2018, show how soon this happens; here it is a few blocks.)
//!
//! Where only the frame's first MCUs are wanted, the pieces share out the data those are
//! estimated to take, and a piece stops once it knows its blocks' true numbers and has decoded
//! the last one wanted (the meetings before it tell it the numbers); a piece whose blocks are no
//! longer needed stops at once.
//!
//! The outputs are the serial decode's to the bit ([`super::block`] leaves the DC term to the
//! end). Whatever does not fit — a guess that never falls into step, data that ends too soon, an
//! error after a meeting — is decoded again serially, which also gives the error a corrupt frame
//! deserves.

use super::entropy::{block, decode_segments, outputs, Bits, Huffman};
use super::header::Frame;
use super::DecodeError;
use std::sync::atomic::{AtomicI64, AtomicUsize, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Mutex;

/// Pieces shorter than this are not worth a thread.
pub(super) const MIN_PIECE: usize = 16 * 1024;

/// Marks sent to the thread before at a time.
const BATCH: usize = 32;

/// Whether `bytes` of an interval are decoded in pieces on `threads` threads.
pub(super) fn worth_splitting(bytes: usize, threads: usize) -> bool {
    threads > 1 && bytes >= MIN_PIECE * threads
}

/// The bytes of the interval `start..end` (the whole scan) that its first `mcus` MCUs are
/// estimated to take, as their share of the frame's MCUs.
pub(super) fn reach(frame: &Frame, (start, end): (usize, usize), mcus: usize) -> usize {
    ((end - start) as u128 * mcus as u128).div_ceil(frame.mcus().max(1) as u128) as usize
}

/// What the pieces tell each other while they decode.
struct Meetings {
    /// Per piece but the last, once it has met the next one's decode: how far the next piece's
    /// own block numbers are behind its own ([`UNMET`] before).
    behind: Vec<AtomicI64>,
    /// The first piece whose decode reached the last block wanted: the pieces after it are not
    /// needed.
    ended: AtomicUsize,
}

const UNMET: i64 = i64::MIN;

impl Meetings {
    fn new(pieces: usize) -> Meetings {
        Meetings { behind: (1..pieces).map(|_| AtomicI64::new(UNMET)).collect(), ended: AtomicUsize::new(usize::MAX) }
    }

    /// What piece `i` adds to its own block numbers to make them the frame's, once the
    /// meetings before it are known.
    fn offset(&self, i: usize) -> Option<i64> {
        self.behind[..i].iter().map(|b| Some(b.load(Ordering::Acquire)).filter(|&b| b != UNMET)).sum()
    }
}

/// Where a decoder stood where it believed an MCU started.
#[derive(Clone, Copy, Debug)]
struct Mark {
    /// The interval's bit, stuffing removed.
    bit: u64,
    /// Blocks the decoder had decoded.
    blocks: usize,
    predictors: [i32; 4],
}

/// A block: what its AC coefficients add to its outputs, and its DC value.
type Block = ([f32; 4], i32);
type Blocks = Vec<Block>;

/// The buffers of earlier frames' guesses, kept for the next frame's: a guess's blocks take
/// megabytes, and memory fresh from the system is paid for again page by page.
static SPARE: Mutex<Vec<(Blocks, Vec<Mark>)>> = Mutex::new(Vec::new());

/// A guess's buffers, empty, from an earlier frame where one was kept, with room for `blocks`.
fn spare(blocks: usize) -> (Blocks, Vec<Mark>) {
    let (mut b, mut marks) = SPARE.lock().ok().and_then(|mut spare| spare.pop()).unwrap_or_default();
    b.clear();
    b.reserve(blocks);
    marks.clear();
    (b, marks)
}

/// What one thread decoded.
struct Piece {
    blocks: Blocks,
    /// Its MCU starts, in order (the first piece keeps only its last).
    marks: Vec<Mark>,
    /// The bits where it started over after an error.
    restarts: Vec<u64>,
    /// Where it fell into step with the next piece's decode: its own mark and the next one's.
    met: Option<(Mark, Mark)>,
}

/// Decodes the interval `data` (a frame's whole scan) into `coarse`, as
/// [`decode_segments`] would (as many MCUs as it holds), on `threads` threads; returns how many
/// pieces made it up (1 where it was decoded again serially).
pub(super) fn decode(frame: &Frame, data: &[u8], threads: usize, coarse: &mut [u8]) -> Result<usize, DecodeError> {
    let tables = frame.tables()?;
    let total_bits = unstuffed(data) as u64 * 8;
    let wanted = coarse.len() / 4;
    let starts = piece_starts(data, reach(frame, (0, data.len()), wanted / frame.blocks_per_mcu), threads);
    let meetings = Meetings::new(threads);
    // Piece i sends its marks to piece i - 1 over channel i - 1.
    let (mut senders, mut receivers): (Vec<_>, Vec<_>) = (1..threads).map(|_| channel::<Vec<Mark>>()).unzip();
    let mut direct = Some(&mut *coarse);
    let mut jobs: Vec<_> = starts
        .iter()
        .enumerate()
        .map(|(i, &(byte, bit))| {
            let publish = if i > 0 { Some(senders.remove(0)) } else { None };
            let next = (i + 1 < threads).then(|| (starts[i + 1].1, receivers.remove(0)));
            let (tables, out, meetings) = (&tables, direct.take(), &meetings);
            let at = Start { piece: i, first_bit: bit, total_bits, wanted };
            move || decode_piece(frame, tables, &data[byte..], at, out, next, publish, meetings)
        })
        .collect();
    // The guesses on threads of their own, the first piece on this one.
    let first = jobs.remove(0);
    let pieces: Vec<Result<Piece, DecodeError>> = std::thread::scope(|scope| {
        let guesses: Vec<_> = jobs.into_iter().map(|job| scope.spawn(job)).collect();
        let first = first();
        let guesses = guesses
            .into_iter()
            .map(|h| h.join().unwrap_or(Err(super::DecodeError::Corrupt("a decoder thread panicked"))));
        std::iter::once(first).chain(guesses).collect()
    });
    // Only the first piece's decode is no guess: its error is the frame's.
    let pieces = pieces.into_iter().collect::<Result<Vec<_>, _>>()?;
    let laid_out = layout(&pieces, wanted, total_bits);
    if let Some(spans) = &laid_out {
        write(frame, &pieces, spans, threads, coarse);
    }
    if let Ok(mut spare) = SPARE.lock() {
        spare.extend(pieces.into_iter().skip(1).map(|p| (p.blocks, p.marks)));
        spare.truncate(threads);
    }
    match laid_out {
        Some(spans) => Ok(spans.len()),
        None => decode_segments(frame, data, &[(0, data.len())], 0, coarse).map(|()| 1),
    }
}

/// The bytes of `data` once its stuffed zero bytes are removed (each 0xFF in entropy-coded data is
/// followed by one).
fn unstuffed(data: &[u8]) -> usize {
    data.len() - data.iter().filter(|&&b| b == 0xFF).count()
}

/// Where each piece starts, `threads` equal shares of the first `reach` bytes of `data`: (byte
/// in `data`, bit of the interval with stuffing removed). Never between a 0xFF and its stuffed
/// zero.
fn piece_starts(data: &[u8], reach: usize, threads: usize) -> Vec<(usize, u64)> {
    let mut starts = vec![(0, 0)];
    for i in 1..threads {
        let mut at = (reach.min(data.len()) * i / threads).max(1);
        while at < data.len() && data[at - 1] == 0xFF {
            at += 1;
        }
        starts.push((at, unstuffed(&data[..at]) as u64 * 8));
    }
    starts
}

/// Where a piece's decode starts, and how far it may go.
struct Start {
    /// Which piece it is.
    piece: usize,
    /// The interval's bit, stuffing removed.
    first_bit: u64,
    /// The interval's length in bits.
    total_bits: u64,
    /// The blocks wanted, from the interval's first.
    wanted: usize,
}

/// Decodes from `data` (which starts at `at.first_bit` of the interval) to the meeting with the
/// next piece's decode, to the last block wanted, or to the interval's end. A guess (every piece
/// but the first) starts as if an MCU began there and starts over after an error; the first
/// piece's error is returned. The first piece, whose blocks are numbered right and whose
/// predictors are the true ones, writes its outputs straight into `direct` (the frame's); the
/// others keep what [`write`] needs.
#[allow(clippy::too_many_arguments)]
fn decode_piece(
    frame: &Frame,
    tables: &[(&Huffman, &Huffman)],
    data: &[u8],
    at: Start,
    mut direct: Option<&mut [u8]>,
    next: Option<(u64, Receiver<Vec<Mark>>)>,
    publish: Option<Sender<Vec<Mark>>>,
    meetings: &Meetings,
) -> Result<Piece, DecodeError> {
    let Start { piece: index, first_bit, total_bits, wanted } = at;
    let guess = index > 0;
    let mut offset = (!guess).then_some(0);
    let mut bits = Bits::new(data, first_bit / 8);
    let mut predictors = [0i32; 4];
    let total = frame.mcus() * frame.blocks_per_mcu;
    let (blocks, marks) = match direct {
        Some(_) => Default::default(),
        // A guess decodes to the end at most: its share of the data's blocks, and some.
        None => spare((total as f64 * (total_bits - first_bit) as f64 / total_bits as f64 * 1.25) as usize + 64),
    };
    let mut piece = Piece { blocks, marks, restarts: Vec::new(), met: None };
    let mut decoded = 0;
    let mut batch = Vec::with_capacity(BATCH);
    // The next piece's marks as they come, and how far they are read.
    let (mut theirs, mut seen, mut their_end) = (Vec::<Mark>::new(), 0, next.is_none());
    'mcus: loop {
        let mark = Mark { bit: bits.position(), blocks: decoded, predictors };
        if guess || piece.marks.is_empty() {
            piece.marks.push(mark);
        } else {
            piece.marks[0] = mark;
        }
        if let Some(tx) = &publish {
            batch.push(mark);
            if batch.len() == BATCH {
                let _ = tx.send(std::mem::replace(&mut batch, Vec::with_capacity(BATCH)));
            }
        }
        if guess && meetings.ended.load(Ordering::Relaxed) < index {
            break; // an earlier piece reached the last block wanted
        }
        offset = offset.or_else(|| meetings.offset(index));
        if offset.is_some_and(|o| decoded as i64 + o >= wanted as i64) {
            meetings.ended.fetch_min(index, Ordering::Relaxed);
            break; // the last block wanted is decoded
        }
        if mark.bit > total_bits + 8 {
            break; // past the data
        }
        if let Some((start, rx)) = &next {
            if !their_end && mark.bit >= *start {
                while !their_end {
                    while seen < theirs.len() && theirs[seen].bit < mark.bit {
                        seen += 1;
                    }
                    if seen < theirs.len() {
                        break;
                    }
                    match rx.recv() {
                        Ok(more) => (theirs, seen) = (more, 0),
                        Err(_) => their_end = true,
                    }
                }
                if !their_end && theirs[seen].bit == mark.bit {
                    let behind = mark.blocks as i64 - theirs[seen].blocks as i64;
                    meetings.behind[index].store(behind, Ordering::Release);
                    piece.met = Some((mark, theirs[seen]));
                    break;
                }
            }
        }
        for &ci in &frame.plan {
            let (dc, ac) = tables[ci];
            match block(&mut bits, dc, ac, &frame.weights[ci], &mut predictors[ci]) {
                Ok(sums) => {
                    match direct.as_deref_mut() {
                        Some(out) => out[decoded * 4..][..4].copy_from_slice(&outputs(
                            predictors[ci],
                            &frame.weights[ci][0],
                            sums,
                        )),
                        None => piece.blocks.push((sums, predictors[ci])),
                    }
                    decoded += 1;
                }
                Err(e) if !guess => {
                    meetings.ended.store(0, Ordering::Relaxed); // no guess is needed now
                    return Err(e);
                }
                Err(_) => {
                    bits.skip_bit();
                    predictors = [0; 4];
                    piece.restarts.push(bits.position());
                    continue 'mcus;
                }
            }
        }
    }
    if let Some(tx) = &publish {
        if !batch.is_empty() {
            let _ = tx.send(batch);
        }
    }
    Ok(piece)
}

/// One stretch of the frame's blocks out of one piece.
struct Span {
    piece: usize,
    /// The piece's own block numbers.
    from: usize,
    to: usize,
    /// What its DC predictors lack.
    offset: [i32; 4],
}

/// The pieces' blocks that make up the frame's first `total`, in order, or `None` where they do
/// not fit together.
fn layout(pieces: &[Piece], total: usize, total_bits: u64) -> Option<Vec<Span>> {
    let (mut spans, mut done, mut from, mut offset) = (Vec::new(), 0usize, 0usize, [0i32; 4]);
    let mut from_bit = 0u64;
    for (i, piece) in pieces.iter().enumerate() {
        let (to, to_bit, next) = match piece.met {
            Some((mine, _)) if mine.blocks < from => return None,
            Some((mine, theirs)) if done + (mine.blocks - from) < total => {
                (mine.blocks, mine.bit, Some((mine, theirs)))
            }
            // No meeting, or one past the last block wanted: the piece ends the frame.
            _ => {
                let to = from + (total - done);
                let end = piece.marks.partition_point(|m| m.blocks < to);
                let mark = piece.marks.get(end).filter(|m| m.blocks == to)?;
                if mark.bit > total_bits + 8 {
                    return None; // the data ends too soon
                }
                (to, mark.bit, None)
            }
        };
        if piece.restarts.iter().any(|&r| r > from_bit && r <= to_bit) {
            return None;
        }
        spans.push(Span { piece: i, from, to, offset });
        done += to - from;
        let Some((mine, theirs)) = next else { return (done == total).then_some(spans) };
        offset = std::array::from_fn(|c| mine.predictors[c].wrapping_add(offset[c]).wrapping_sub(theirs.predictors[c]));
        (from, from_bit) = (theirs.blocks, theirs.bit);
    }
    None
}

/// Writes the outputs of the spans after the first (which the first piece wrote) into
/// `coarse`, shared out between `threads` threads at MCU boundaries.
fn write(frame: &Frame, pieces: &[Piece], spans: &[Span], threads: usize, coarse: &mut [u8]) {
    let bpm = frame.blocks_per_mcu;
    let first = spans[0].to - spans[0].from;
    let rest: usize = spans[1..].iter().map(|s| s.to - s.from).sum();
    let share = (rest / bpm).div_ceil(threads).max(1) * bpm;
    // (blocks, their DC offsets, where they go), at most `share` blocks each.
    let mut jobs = Vec::new();
    let mut out = &mut coarse[first * 4..];
    for span in &spans[1..] {
        for blocks in pieces[span.piece].blocks[span.from..span.to].chunks(share) {
            let (mine, others) = std::mem::take(&mut out).split_at_mut(blocks.len() * 4);
            out = others;
            jobs.push((blocks, span.offset, mine));
        }
    }
    let run = |(blocks, offset, out): (&[Block], [i32; 4], &mut [u8])| {
        // Every job starts at an MCU.
        let plan = frame.plan.iter().cycle();
        for ((o, &(sums, dc)), &ci) in out.chunks_exact_mut(4).zip(blocks).zip(plan) {
            o.copy_from_slice(&outputs(dc.wrapping_add(offset[ci]), &frame.weights[ci][0], sums));
        }
    };
    // All but the last on threads of their own, the last on this one.
    let last = jobs.pop();
    std::thread::scope(|scope| {
        for job in jobs {
            scope.spawn(move || run(job));
        }
        if let Some(job) = last {
            run(job);
        }
    });
}
