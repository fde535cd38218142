//! Splitting a raw receiver byte stream into frames (pure): NMEA sentences, UBX frames and GREIS
//! messages, mixed on one port in any order, fed in chunks of any size.
//!
//! The scanner tries, at each position, the protocols whose first byte fits (`$` NMEA, `0xB5 0x62`
//! UBX, two id characters + three hex digits GREIS). A frame whose checksum fails is counted and the
//! scan moves on by **one byte**, not by the frame's claimed length: a flipped bit in a length field
//! must not swallow the good frames behind it. Nothing is emitted before its checksum has been
//! verified. Bytes that belong to no frame are counted as skipped; CR/LF between frames are not.
//!
//! GREIS has the weakest framing (any two printable characters and three hex digits, an 8-bit
//! checksum): inside garbage, one candidate in 256 would pass by chance and swallow the frames
//! behind it. As gpsd does, a GREIS message is therefore accepted from "ground" only when it starts an
//! epoch (`[~~]`) or is a text message ([NP], [RE], [ER]); any other id only directly after another
//! GREIS message (the receiver sends an epoch's messages back to back).

use super::{greis, nmea, ubx};
use serde::Serialize;

/// Which protocols to look for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Protocols {
    pub nmea: bool,
    pub ubx: bool,
    pub greis: bool,
}

impl Protocols {
    pub const ALL: Protocols = Protocols {
        nmea: true,
        ubx: true,
        greis: true,
    };
    pub const NMEA: Protocols = Protocols {
        nmea: true,
        ubx: false,
        greis: false,
    };
    pub const UBX: Protocols = Protocols {
        nmea: false,
        ubx: true,
        greis: false,
    };
    pub const GREIS: Protocols = Protocols {
        nmea: false,
        ubx: false,
        greis: true,
    };
}

/// One frame, borrowed from the scanner's buffer, checksum verified.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame<'a> {
    /// `$…*HH`
    Nmea(&'a [u8]),
    Ubx {
        class: u8,
        id: u8,
        payload: &'a [u8],
    },
    /// Header + body.
    Greis(&'a [u8]),
}

/// What the scanner saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct ScanStats {
    pub bytes: u64,
    pub nmea_frames: u64,
    pub ubx_frames: u64,
    pub greis_frames: u64,
    pub nmea_bad_checksum: u64,
    pub ubx_bad_checksum: u64,
    pub greis_bad_checksum: u64,
    /// GREIS replies, which carry no checksum: skipped, never decoded.
    pub greis_unchecked: u64,
    /// Bytes that were part of no valid frame.
    pub skipped_bytes: u64,
    /// Bytes left in an incomplete frame when the stream ended.
    pub truncated_bytes: u64,
}

impl ScanStats {
    pub fn frames(&self) -> u64 {
        self.nmea_frames + self.ubx_frames + self.greis_frames
    }
    pub fn bad_checksums(&self) -> u64 {
        self.nmea_bad_checksum + self.ubx_bad_checksum + self.greis_bad_checksum
    }
}

/// Largest frame (a UBX frame of [`ubx::MAX_PAYLOAD`]); more bytes without a frame are dropped.
const MAX_PENDING: usize = ubx::MAX_PAYLOAD + 8;

#[derive(Debug, Clone)]
pub struct Scanner {
    pub protocols: Protocols,
    buf: Vec<u8>,
    stats: ScanStats,
    /// The last thing scanned was a GREIS message (only CR/LF since).
    greis_run: bool,
}

enum Step {
    Frame(usize),
    /// Skip one byte; `bad`: a frame candidate failed its checksum (already counted).
    Skip,
    /// Separator byte (CR/LF).
    Sep,
    /// Need more bytes to decide.
    Wait,
}

impl Scanner {
    pub fn new(protocols: Protocols) -> Self {
        Scanner {
            protocols,
            buf: Vec::with_capacity(4096),
            stats: ScanStats::default(),
            greis_run: false,
        }
    }

    pub fn stats(&self) -> &ScanStats {
        &self.stats
    }

    /// Feeds a chunk; `on_frame` sees every complete, checksum-valid frame in stream order.
    pub fn push<F: FnMut(Frame<'_>)>(&mut self, data: &[u8], mut on_frame: F) {
        self.stats.bytes += data.len() as u64;
        if self.buf.is_empty() {
            let used = scan(
                self.protocols,
                &mut self.stats,
                &mut self.greis_run,
                data,
                &mut on_frame,
            );
            self.buf.extend_from_slice(&data[used..]);
        } else {
            self.buf.extend_from_slice(data);
            let used = scan(
                self.protocols,
                &mut self.stats,
                &mut self.greis_run,
                &self.buf,
                &mut on_frame,
            );
            self.buf.drain(..used);
        }
        if self.buf.len() > MAX_PENDING {
            // No frame is this long: the oldest bytes are garbage.
            let drop = self.buf.len() - MAX_PENDING;
            self.stats.skipped_bytes += drop as u64;
            self.buf.drain(..drop);
        }
    }

    /// The stream ended: what is left is a truncated frame.
    pub fn finish(&mut self) {
        self.stats.truncated_bytes += self.buf.len() as u64;
        self.buf.clear();
    }
}

fn greis_may_start(buf: &[u8], run: bool) -> bool {
    run || matches!(
        buf,
        [b'~', b'~', ..] | [b'N', b'P', ..] | [b'R', b'E', ..] | [b'E', b'R', ..]
    ) || buf.len() < 2
}

fn scan<F: FnMut(Frame<'_>)>(
    p: Protocols,
    st: &mut ScanStats,
    greis_run: &mut bool,
    buf: &[u8],
    on: &mut F,
) -> usize {
    let mut i = 0;
    let n = buf.len();
    while i < n {
        let b = buf[i];
        let mut greis_frame = false;
        let step = match b {
            b'\r' | b'\n' => Step::Sep,
            b'$' if p.nmea => match nmea::frame(&buf[i..]) {
                (
                    nmea::Framed::Sentence {
                        start,
                        end,
                        consumed,
                    },
                    true,
                ) => {
                    st.nmea_frames += 1;
                    on(Frame::Nmea(&buf[i + start..i + end]));
                    Step::Frame(consumed)
                }
                (nmea::Framed::Sentence { .. }, false) => {
                    st.nmea_bad_checksum += 1;
                    Step::Skip
                }
                (nmea::Framed::Incomplete, _) => Step::Wait,
                (nmea::Framed::No, _) => Step::Skip,
            },
            0xB5 if p.ubx => {
                if i + 1 >= n {
                    Step::Wait
                } else if buf[i + 1] != 0x62 {
                    Step::Skip
                } else {
                    match ubx::frame(&buf[i..]) {
                        ubx::Framed::Frame { len, ok: true } => {
                            st.ubx_frames += 1;
                            on(Frame::Ubx {
                                class: buf[i + 2],
                                id: buf[i + 3],
                                payload: &buf[i + 6..i + len - 2],
                            });
                            Step::Frame(len)
                        }
                        ubx::Framed::Frame { ok: false, .. } => {
                            st.ubx_bad_checksum += 1;
                            Step::Skip
                        }
                        ubx::Framed::Incomplete => Step::Wait,
                        ubx::Framed::No => Step::Skip,
                    }
                }
            }
            _ if p.greis && greis::is_id_char(b) && greis_may_start(&buf[i..], *greis_run) => {
                match greis::frame(&buf[i..]) {
                    greis::Framed::Message {
                        len,
                        ok: true,
                        checked: true,
                    } => {
                        st.greis_frames += 1;
                        greis_frame = true;
                        on(Frame::Greis(&buf[i..i + len]));
                        Step::Frame(len)
                    }
                    greis::Framed::Message {
                        checked: false,
                        len,
                        ..
                    } => {
                        st.greis_unchecked += 1;
                        greis_frame = true;
                        Step::Frame(len)
                    }
                    greis::Framed::Message { ok: false, .. } => {
                        st.greis_bad_checksum += 1;
                        Step::Skip
                    }
                    greis::Framed::Incomplete => Step::Wait,
                    greis::Framed::No => Step::Skip,
                }
            }
            _ => Step::Skip,
        };
        match step {
            Step::Frame(len) => {
                *greis_run = greis_frame;
                i += len
            }
            Step::Sep => i += 1,
            Step::Skip => {
                *greis_run = false;
                st.skipped_bytes += 1;
                i += 1;
            }
            Step::Wait => return i,
        }
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(p: Protocols, data: &[u8], chunk: usize) -> (Vec<Vec<u8>>, ScanStats) {
        let mut s = Scanner::new(p);
        let mut out = Vec::new();
        for c in data.chunks(chunk.max(1)) {
            s.push(c, |f| {
                out.push(match f {
                    Frame::Nmea(b) | Frame::Greis(b) => b.to_vec(),
                    Frame::Ubx { class, id, payload } => {
                        let mut v = vec![class, id];
                        v.extend_from_slice(payload);
                        v
                    }
                })
            });
        }
        s.finish();
        (out, *s.stats())
    }

    #[test]
    fn mixed_streams_split_the_same_way_in_any_chunking() {
        let mut data = Vec::new();
        data.extend_from_slice(b"garbage\x00\xff$GPGGA,113258,3238.9148,N,10822.4466,W,2,08,1.1,1577.4,M,-24.6,M,,*4D\r\n");
        data.extend(ubx::encode(0x01, 0x20, &[0u8; 16]));
        data.extend(greis::encode(*b"~~", &[1, 2, 3, 4]));
        data.extend(greis::encode(*b"GT", &[1, 2, 3, 4, 5, 6]));
        // A GREIS message that does not follow another is not accepted (see the module docs).
        data.extend_from_slice(b"xx");
        data.extend(greis::encode(*b"GT", &[1, 2, 3, 4, 5, 6]));
        data.extend_from_slice(b"\r\n$GPGGA,bad*00\r\n");
        data.extend(ubx::encode(0x02, 0x15, &[7u8; 40]));
        let (whole, st) = frames(Protocols::ALL, &data, data.len());
        assert_eq!(whole.len(), 5);
        assert_eq!((st.nmea_frames, st.ubx_frames, st.greis_frames), (1, 2, 2));
        assert_eq!(st.nmea_bad_checksum, 1);
        for chunk in [1, 2, 3, 7, 64] {
            assert_eq!(
                frames(Protocols::ALL, &data, chunk).0,
                whole,
                "chunk {chunk}"
            );
        }
        // Only the enabled protocols.
        assert_eq!(frames(Protocols::NMEA, &data, 5).0.len(), 1);
    }
}
