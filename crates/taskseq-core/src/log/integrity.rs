//! Integrity of an MCAP file: its framing and every checksum it carries.
//!
//! An MCAP file can carry three kinds of checksum (0 means "not computed" and is skipped):
//!
//! - every chunk's `uncompressed_crc`: CRC-32 of the chunk's records after decompression;
//! - the data end record's `data_section_crc`: CRC-32 of every byte from the start of the file
//!   up to the data end record;
//! - the footer's `summary_crc`: CRC-32 from the start of the summary section through the
//!   footer's `summary_offset_start` field.
//!
//! The `mcap` crate's message readers check none of them by default, and a truncated file fails
//! there with whatever error the first unreadable record gives ("bad magic number" for a file
//! whose start is intact). [`check`] reads the whole file once with the crate's sans-I/O linear
//! reader, every checksum on and chunks validated before their messages count, and says what is
//! damaged and which messages before the damage are intact.
//!
//! ```
//! use taskseq_core::log::integrity;
//!
//! let mut bytes = Vec::new();
//! {
//!     let mut w = mcap::Writer::new(std::io::Cursor::new(&mut bytes)).unwrap();
//!     let ch = w.add_channel(0, "/a", "json", &Default::default()).unwrap();
//!     for i in 0..10u64 {
//!         let header = mcap::records::MessageHeader { channel_id: ch, sequence: 0, log_time: i, publish_time: i };
//!         w.write_to_known_channel(&header, b"{}").unwrap();
//!     }
//!     w.finish().unwrap();
//! }
//! assert!(integrity::check(&bytes).unwrap().damage.is_none());
//! let report = integrity::check(&bytes[..bytes.len() / 2]).unwrap();
//! assert!(report.damage.unwrap().contains("truncated"));
//! ```

use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// What [`check`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Integrity {
    /// The file's length in bytes.
    pub len: usize,
    /// Messages read intact, in file order, before the first damaged part.
    pub intact_messages: u64,
    /// Log times (ns) of the earliest and latest intact message, when there is one.
    pub intact_span_ns: Option<(u64, u64)>,
    /// What is damaged, `None` when the framing and every checksum are whole.
    pub damage: Option<String>,
    /// True when the damage lies after the data section's last record (its CRC, the summary,
    /// the footer or the end magic): every message was read.
    pub all_messages_read: bool,
}

impl Integrity {
    /// One sentence for an error message: the damage, then what is intact and what was lost.
    /// Empty when the file is whole.
    pub fn describe(&self) -> String {
        let Some(damage) = &self.damage else {
            return String::new();
        };
        let intact = match self.intact_span_ns {
            Some(_) if self.all_messages_read => format!(
                "all {} message(s) were read (those in chunks passed their chunk CRCs): the damage is in a record outside them",
                self.intact_messages
            ),
            Some((a, b)) => format!(
                "the first {} message(s) are intact (log time {:.3} s to {:.3} s), what follows them is lost",
                self.intact_messages,
                a as f64 * 1e-9,
                b as f64 * 1e-9
            ),
            None => "no message before the damage is intact".to_owned(),
        };
        format!("truncated or corrupt: {damage}; {intact}")
    }
}

/// Checks the framing and checksums of `bytes` (see the module docs).
///
/// # Errors
///
/// A message when `bytes` does not start with the MCAP magic: it is not an MCAP file at all,
/// which is not damage.
pub fn check(bytes: &[u8]) -> std::result::Result<Integrity, String> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(
            "not a readable MCAP file (it does not start with the MCAP magic bytes)".into(),
        );
    }
    let options = LinearReaderOptions::default()
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_check_finishes_after_end_magic(true)
        // A damaged length field is an error rather than an allocation of that many bytes, as
        // long as it claims more than the larger of the file's size and 1 GiB (a chunk may
        // decompress to more than the file, so the bound leaves room for that).
        .with_record_length_limit(bytes.len().max(1 << 30));
    let mut reader = LinearReader::new_with_options(options);
    let mut fed = false;
    // Where the reader was when it failed: past the data end record every message was read.
    let mut past_data_end = false;
    let mut reached_footer = false;
    let mut report = Integrity {
        len: bytes.len(),
        intact_messages: 0,
        intact_span_ns: None,
        damage: None,
        all_messages_read: false,
    };
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(_)) => {
                // The whole file at once, then end of file.
                let n = if fed { 0 } else { bytes.len() };
                reader.insert(n).copy_from_slice(&bytes[..n]);
                reader.notify_read(n);
                fed = true;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                past_data_end |= opcode == op::DATA_END;
                reached_footer |= opcode == op::FOOTER;
                if opcode != op::MESSAGE {
                    continue;
                }
                match mcap::parse_record(opcode, data) {
                    Ok(Record::Message { header, .. }) => {
                        report.intact_messages += 1;
                        let t = header.log_time;
                        report.intact_span_ns = Some(match report.intact_span_ns {
                            None => (t, t),
                            Some((a, b)) => (a.min(t), b.max(t)),
                        });
                    }
                    Ok(_) => {}
                    Err(e) => {
                        report.damage = Some(format!(
                            "message {} cannot be parsed ({e})",
                            report.intact_messages + 1
                        ));
                        return Ok(report);
                    }
                }
            }
            Err(e) => {
                record_damage(&mut report, e, bytes, past_data_end, reached_footer);
                return Ok(report);
            }
        }
    }
    Ok(report)
}

/// Fills in `report` for the reader's error `e`, where the reader was when it failed: past the
/// data end record (every message read) and past the footer.
fn record_damage(
    report: &mut Integrity,
    e: McapError,
    bytes: &[u8],
    past_data_end: bool,
    reached_footer: bool,
) {
    let len = bytes.len();
    report.all_messages_read = past_data_end;
    report.damage = Some(match e {
        McapError::UnexpectedEof | McapError::UnexpectedEoc if reached_footer => {
            format!("truncated: the file ends at byte {len}, inside its end magic")
        }
        McapError::UnexpectedEof | McapError::UnexpectedEoc if past_data_end => {
            format!(
                "truncated: the file ends at byte {len}, inside the summary section after the last message"
            )
        }
        McapError::BadDataCrc { .. } => {
            let outside = unchunked_messages(bytes);
            if outside > 0 {
                // No other CRC covers messages outside chunks: any may be damaged.
                report.intact_messages = 0;
                report.intact_span_ns = None;
                format!(
                    "{}, and {outside} of its messages lie outside chunks, where no other CRC can tell which is damaged",
                    describe_error(&e, len)
                )
            } else {
                report.all_messages_read = true;
                describe_error(&e, len)
            }
        }
        other => describe_error(&other, len),
    });
}

/// Messages stored outside chunks (top-level records), counted up to the first unreadable one.
fn unchunked_messages(bytes: &[u8]) -> usize {
    mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map(|r| {
            r.take_while(Result::is_ok)
                .filter(|r| matches!(r, Ok(Record::Message { .. })))
                .count()
        })
        .unwrap_or(0)
}

/// The reader's error in words a user can act on.
fn describe_error(e: &McapError, len: usize) -> String {
    match e {
        McapError::UnexpectedEof | McapError::UnexpectedEoc => {
            format!("truncated: the file ends at byte {len} before its footer and end magic")
        }
        McapError::BadChunkCrc { saved, calculated } => {
            format!("a chunk fails its CRC (saved {saved:#010x}, computed {calculated:#010x})")
        }
        McapError::BadDataCrc { saved, calculated } => format!(
            "the data section fails its CRC (saved {saved:#010x}, computed {calculated:#010x})"
        ),
        McapError::BadSummaryCrc { saved, calculated } => format!(
            "the summary section fails its CRC (saved {saved:#010x}, computed {calculated:#010x})"
        ),
        McapError::RecordTooLarge { len: n, .. } | McapError::ChunkTooLarge(n) => format!(
            "a record claims {n} bytes, more than a file of {len} bytes can hold (a damaged length field)"
        ),
        McapError::BadMagic => "the end magic is damaged".into(),
        McapError::BytesAfterEndMagic => {
            "bytes follow the end magic (something was appended to the file)".into()
        }
        other => format!("a record cannot be read ({other})"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn log(
        messages: u64,
        chunk_size: Option<u64>,
        compression: Option<mcap::Compression>,
    ) -> Vec<u8> {
        let mut bytes = Vec::new();
        {
            let options = mcap::WriteOptions::new()
                .use_chunks(chunk_size.is_some())
                .chunk_size(chunk_size)
                .compression(compression);
            let mut w = options
                .create(std::io::Cursor::new(&mut bytes))
                .expect("writer");
            let ch = w
                .add_channel(0, "/a", "json", &Default::default())
                .expect("channel");
            for i in 0..messages {
                let header = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: i as u32,
                    log_time: i * 1_000_000,
                    publish_time: i * 1_000_000,
                };
                let data = format!("{{\"i\": {i}, \"pad\": \"{}\"}}", "x".repeat(40));
                w.write_to_known_channel(&header, data.as_bytes())
                    .expect("write");
            }
            w.finish().expect("finish");
        }
        bytes
    }

    #[test]
    fn a_whole_file_is_whole_and_counts_its_messages() {
        for chunk in [None, Some(1024)] {
            let r = check(&log(200, chunk, Some(mcap::Compression::Zstd))).unwrap();
            assert_eq!(r.damage, None, "{chunk:?}");
            assert_eq!(r.intact_messages, 200);
            assert_eq!(r.intact_span_ns, Some((0, 199_000_000)));
            assert_eq!(r.describe(), "");
        }
    }

    #[test]
    fn every_cut_point_is_reported_as_truncation_with_the_intact_prefix() {
        let bytes = log(200, Some(1024), Some(mcap::Compression::Zstd));
        for cut in (9..bytes.len()).step_by(97).chain([bytes.len() - 1]) {
            let r = check(&bytes[..cut]).unwrap();
            let damage = r.damage.clone().unwrap_or_default();
            assert!(damage.contains("truncated"), "cut {cut}: {damage}");
            assert!(r.intact_messages <= 200, "cut {cut}");
            assert!(r.describe().starts_with("truncated or corrupt: "));
        }
        assert!(check(&bytes[..4]).is_err(), "no magic: not an MCAP file");
    }

    #[test]
    fn every_flipped_byte_range_is_found_by_a_checksum_or_the_framing() {
        let bytes = log(200, Some(1024), Some(mcap::Compression::Zstd));
        let mut missed = Vec::new();
        for start in (8..bytes.len() - 8).step_by(61) {
            let mut broken = bytes.clone();
            let end = (start + 4).min(bytes.len() - 8);
            for b in &mut broken[start..end] {
                *b ^= 0xA5;
            }
            match check(&broken) {
                Ok(r) if r.damage.is_some() => {}
                other => missed.push((start, other)),
            }
        }
        assert!(missed.is_empty(), "flips not found: {missed:?}");
    }

    #[test]
    fn a_chunk_crc_failure_keeps_the_messages_of_the_chunks_before_it() {
        // Uncompressed chunks, so that a message's text can be found in the file and changed.
        let bytes = log(400, Some(2048), None);
        let at = bytes
            .windows(9)
            .position(|w| w == b"\"i\": 300,")
            .expect("message 300 in the file");
        let mut broken = bytes.clone();
        broken[at + 6] ^= 0x01; // "i": 300 -> "i": 310
        let r = check(&broken).unwrap();
        assert!(
            r.damage.as_deref().unwrap().contains("chunk fails its CRC"),
            "{r:?}"
        );
        assert!(!r.all_messages_read);
        assert!(r.intact_messages > 0 && r.intact_messages <= 300, "{r:?}");
        assert!(r.describe().contains("what follows them is lost"));
        // A damaged index after the chunks: every message was read, and the report says so.
        let r = check(&flipped_after_last_message(&bytes)).unwrap();
        assert!(r.damage.is_some() && r.all_messages_read, "{r:?}");
        assert_eq!(r.intact_messages, 400);
        assert!(
            r.describe().contains("all 400 message(s) were read"),
            "{}",
            r.describe()
        );
    }

    #[test]
    fn damage_after_the_last_message_says_every_message_was_read() {
        let bytes = log(100, Some(1024), Some(mcap::Compression::Zstd));
        let len = bytes.len();
        let r = check(&bytes[..len - 3]).unwrap();
        assert!(
            r.damage
                .as_deref()
                .unwrap()
                .contains("inside its end magic"),
            "{r:?}"
        );
        assert!(r.all_messages_read && r.intact_messages == 100);
        let r = check(&bytes[..len - 40]).unwrap();
        assert!(
            r.damage
                .as_deref()
                .unwrap()
                .contains("inside the summary section"),
            "{r:?}"
        );
        assert!(r.all_messages_read);
        let r = check(&[&bytes[..], b"x"].concat()).unwrap();
        assert!(r.damage.as_deref().unwrap().contains("appended"), "{r:?}");
        assert!(r.all_messages_read);
    }

    #[test]
    fn a_data_crc_failure_with_messages_outside_chunks_trusts_none_of_them() {
        let bytes = log(50, None, None);
        let at = bytes
            .windows(8)
            .position(|w| w == b"\"i\": 30,")
            .expect("message 30 in the file");
        let mut broken = bytes.clone();
        broken[at + 6] ^= 0x01;
        let r = check(&broken).unwrap();
        let damage = r.damage.clone().unwrap();
        assert!(
            damage.contains("data section fails its CRC")
                && damage.contains("50 of its messages lie outside chunks"),
            "{damage}"
        );
        assert!(!r.all_messages_read && r.intact_messages == 0, "{r:?}");
        assert!(
            r.describe()
                .contains("no message before the damage is intact")
        );
    }

    /// `bytes` with one byte flipped in the summary section (after the data end record).
    fn flipped_after_last_message(bytes: &[u8]) -> Vec<u8> {
        let footer = bytes.len() - 8 - 29;
        let summary_start =
            u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
        let mut b = bytes.to_vec();
        b[summary_start + 12] ^= 0x10;
        b
    }
}
