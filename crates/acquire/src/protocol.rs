//! The tracking arm's A/D board protocol (docs/protocol.md): line-based ASCII a person can
//! read in a terminal, `$BODY*CS\r\n` with CS the XOR of BODY's bytes as two hex digits.
//!
//! Host -> board: `$P` poll (one sample), `$I` identify. Board -> host:
//! `$S,<seq>,<board_us>,<c0>,<c1>,<c2>` a sample (12-bit counts), `$I,<model>,<version>,
//! <channels>,<bits>` identity, `$E,<code>,<text>` an error.

/// Largest accepted line (bytes, without the line end); longer input is garbage.
pub const MAX_LINE: usize = 96;

/// A command to the board.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Command {
    /// Take and send one sample.
    Poll,
    /// Send the identity line.
    Identify,
}

/// A message from the board.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Message {
    /// One sample of the three potentiometers.
    Sample {
        /// Sequence number (wraps at 2^32).
        seq: u32,
        /// Board clock, microseconds since power-up.
        board_us: u64,
        /// 12-bit counts per channel.
        counts: [u16; 3],
    },
    /// The board's identity.
    Ident {
        /// Model name.
        model: String,
        /// Firmware version.
        version: String,
        /// Channels.
        channels: u8,
        /// Bits per sample.
        bits: u8,
    },
    /// The board reports an error.
    Error {
        /// Numeric code.
        code: u16,
        /// Text.
        text: String,
    },
}

/// Why a line was not a message.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// No `$` start or `*` checksum separator.
    #[error("not a frame: {0:?}")]
    Framing(String),
    /// Checksum mismatch.
    #[error("checksum {got:02X} != computed {want:02X}")]
    Checksum {
        /// Received.
        got: u8,
        /// Computed.
        want: u8,
    },
    /// Well framed but with bad fields.
    #[error("bad fields: {0}")]
    Fields(String),
}

/// XOR of the bytes.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |a, b| a ^ b)
}

/// `$BODY*CS\r\n`.
pub fn frame(body: &str) -> String {
    format!("${body}*{:02X}\r\n", checksum(body.as_bytes()))
}

impl Command {
    /// The wire form.
    pub fn encode(&self) -> String {
        frame(match self {
            Command::Poll => "P",
            Command::Identify => "I",
        })
    }
}

impl Message {
    /// The wire form.
    pub fn encode(&self) -> String {
        match self {
            Message::Sample { seq, board_us, counts } => {
                frame(&format!("S,{seq},{board_us},{},{},{}", counts[0], counts[1], counts[2]))
            }
            Message::Ident { model, version, channels, bits } => {
                frame(&format!("I,{model},{version},{channels},{bits}"))
            }
            Message::Error { code, text } => frame(&format!("E,{code},{text}")),
        }
    }
}

fn split_frame(line: &str) -> Result<&str, ParseError> {
    let line = line.trim_end_matches(['\r', '\n']);
    let start = line.rfind('$').ok_or_else(|| ParseError::Framing(line.into()))?;
    let line = &line[start + 1..];
    let (body, cs) = line.rsplit_once('*').ok_or_else(|| ParseError::Framing(line.into()))?;
    let got = u8::from_str_radix(cs, 16).map_err(|_| ParseError::Framing(line.into()))?;
    if cs.len() != 2 {
        return Err(ParseError::Framing(line.into()));
    }
    let want = checksum(body.as_bytes());
    if got != want {
        return Err(ParseError::Checksum { got, want });
    }
    Ok(body)
}

/// Parses one board line (text after the last `$`; the line end is optional).
pub fn parse_message(line: &str) -> Result<Message, ParseError> {
    let body = split_frame(line)?;
    let f: Vec<&str> = body.split(',').collect();
    let bad = |m: &str| ParseError::Fields(format!("{m}: {body:?}"));
    match f.as_slice() {
        ["S", seq, us, c0, c1, c2] => {
            let seq = seq.parse().map_err(|_| bad("sequence number"))?;
            let board_us = us.parse().map_err(|_| bad("board time"))?;
            let mut counts = [0u16; 3];
            for (c, s) in counts.iter_mut().zip([c0, c1, c2]) {
                *c = s.parse().ok().filter(|v| *v < 4096).ok_or_else(|| bad("count out of 0..4095"))?;
            }
            Ok(Message::Sample { seq, board_us, counts })
        }
        ["I", model, version, ch, bits] => Ok(Message::Ident {
            model: model.to_string(),
            version: version.to_string(),
            channels: ch.parse().map_err(|_| bad("channels"))?,
            bits: bits.parse().map_err(|_| bad("bits"))?,
        }),
        ["E", code, text @ ..] => {
            Ok(Message::Error { code: code.parse().map_err(|_| bad("error code"))?, text: text.join(",") })
        }
        _ => Err(bad("unknown message")),
    }
}

/// Parses one host line.
pub fn parse_command(line: &str) -> Result<Command, ParseError> {
    match split_frame(line)? {
        "P" => Ok(Command::Poll),
        "I" => Ok(Command::Identify),
        other => Err(ParseError::Fields(format!("unknown command {other:?}"))),
    }
}

/// Splits a byte stream into lines: tolerant of partial reads, garbage and over-long
/// runs (dropped and counted), never grows past [`MAX_LINE`].
#[derive(Debug, Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    /// Bytes thrown away (over-long lines, non-text).
    pub dropped_bytes: u64,
}

impl LineSplitter {
    /// Feeds bytes; calls `on_line` for every complete line (without its end).
    pub fn feed(&mut self, bytes: &[u8], mut on_line: impl FnMut(&str)) {
        for &b in bytes {
            match b {
                b'\n' | b'\r' => {
                    if !self.buf.is_empty() {
                        // Lossy: garbage bytes before a frame must not hide the frame.
                        on_line(&String::from_utf8_lossy(&self.buf));
                        self.buf.clear();
                    }
                }
                _ => {
                    if self.buf.len() >= MAX_LINE {
                        self.dropped_bytes += self.buf.len() as u64;
                        self.buf.clear();
                    }
                    self.buf.push(b);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_and_checksums() {
        let m = Message::Sample { seq: 42, board_us: 1_234_567, counts: [0, 2048, 4095] };
        let w = m.encode();
        assert_eq!(w, format!("$S,42,1234567,0,2048,4095*{:02X}\r\n", checksum(b"S,42,1234567,0,2048,4095")));
        assert_eq!(parse_message(&w), Ok(m));
        let id = Message::Ident { model: "ECHO3D-ARM".into(), version: "1.0".into(), channels: 3, bits: 12 };
        assert_eq!(parse_message(&id.encode()), Ok(id));
        let e = Message::Error { code: 3, text: "adc, overrun".into() };
        assert_eq!(parse_message(&e.encode()), Ok(e));
        assert_eq!(parse_command(&Command::Poll.encode()), Ok(Command::Poll));
        let mut bad = w.clone().into_bytes();
        bad[4] = b'3';
        assert!(matches!(parse_message(std::str::from_utf8(&bad).unwrap()), Err(ParseError::Checksum { .. })));
        assert!(parse_message("$S,1,2,3,4,5000*").is_err());
        assert!(matches!(parse_message(&frame("S,1,2,3,4,5000")), Err(ParseError::Fields(_))));
        // Garbage before the frame is ignored.
        assert!(parse_message(&format!(
            "\u{1}xx{}",
            Message::Sample { seq: 1, board_us: 2, counts: [3, 4, 5] }.encode()
        ))
        .is_ok());
    }

    #[test]
    fn splitter_handles_partial_and_long_lines() {
        let mut s = LineSplitter::default();
        let mut lines = Vec::new();
        s.feed(b"$P*50\r\n$I*4", |l| lines.push(l.to_string()));
        s.feed(b"9\r\n", |l| lines.push(l.to_string()));
        assert_eq!(lines, vec!["$P*50", "$I*49"]);
        let junk = vec![b'x'; 1000];
        s.feed(&junk, |l| lines.push(l.to_string()));
        s.feed(b"\n", |l| lines.push(l.to_string()));
        assert!(s.dropped_bytes >= 900);
        assert!(lines.last().is_some_and(|l| l.len() <= MAX_LINE));
    }
}

#[cfg(test)]
mod fuzz_tests {
    use super::*;

    proptest::proptest! {
        /// The board protocol on arbitrary bytes: the splitter yields bounded lines and the
        /// parser an error or a message, never a panic.
        #[test]
        fn arbitrary_serial_bytes_never_panic(chunks in proptest::collection::vec(proptest::collection::vec(proptest::num::u8::ANY, 0..120), 0..8)) {
            let mut split = LineSplitter::default();
            for c in &chunks {
                split.feed(c, |line| {
                    let _ = parse_message(line);
                });
            }
        }

        /// Lines that look like frames, with any fields.
        #[test]
        fn frame_like_lines_never_panic(body in "[SIE$*,0-9A-Fa-z.-]{0,90}") {
            let _ = parse_message(&body);
            let cs = body.bytes().fold(0u8, |a, b| a ^ b);
            let _ = parse_message(&format!("${body}*{cs:02X}"));
        }
    }
}
