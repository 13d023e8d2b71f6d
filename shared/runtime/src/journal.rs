//! The run's journal: an append-only file `runs/<run-id>/journal.bin`, and the one reader
//! that tells an intact journal from a damaged one.
//!
//! Layout (little endian), version 2:
//! ```text
//! file header, 32 bytes: magic "PHRLJRNL" | version u32 | header_len u32 | run_id u64 | 0 u64
//! record header, 48 bytes:
//!   magic u32 "RECD" | topic u32 | sender u32 | payload_len u32
//!   sequence u64 | episode u64 | receive_time_ns u64
//!   checksum u64 (of the record header's first 40 bytes, then the payload)
//! payload: payload_len bytes, then zero padding to a multiple of 8
//! ```
//! Version 1 had a checksum of the payload alone (the record header's fields were not covered)
//! and its messages had no `Header::mac`: it is refused with a message saying so.
//!
//! Every record is written with one `write` call on an unbuffered file, so once `append`
//! returns the bytes are in the kernel (a crash of the writer loses at most the record being
//! written). The reader stops at the first record that is not intact and describes it as a
//! [`Damage`]: where (byte offset), what is wrong (cut short, bad record magic, unknown topic,
//! a length beyond its topic's size, checksum mismatch) and what is lost (the bytes from there
//! to the end, and how many intact-looking records a resynchronising scan finds among them).
//! [`Journal::records`] yields the intact prefix; whoever reads a journal for a user decides
//! whether damage is an error ([`Journal::check`]) or the prefix is enough (`--salvage`).
//! A file with a bad magic or an unknown version is refused outright ([`JournalError`]).
//!
//! Payloads start at 8-byte aligned offsets of an 8-byte aligned buffer, so
//! [`prefhrl_protocol::Input::from_bytes`] decodes them in place.
//!
//! Trailing zero bytes of a payload are not stored (`payload_len` is the stored length, a
//! multiple of 8): messages are built from all-zero samples, so a Dataset with 30 of its 2048
//! rows in use takes 4 KB instead of 400 KB. The reader pads such a payload back to the size of
//! its topic's type (`Record::payload` is then an owned, aligned copy).

use anyhow::Context;
use prefhrl_protocol::{Input, Message, ProcessId, Topic, as_bytes};
use std::fmt;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8; 8] = b"PHRLJRNL";
/// The version this build writes.
pub const VERSION: u32 = 2;
/// The oldest version this build reads (version 1 checksummed payloads only, and its messages
/// had no MAC field in their header: another layout).
pub const OLDEST_READABLE_VERSION: u32 = 2;
pub const FILE_HEADER_LEN: usize = 32;
pub const RECORD_MAGIC: u32 = u32::from_le_bytes(*b"RECD");
pub const RECORD_HEADER_LEN: usize = 48;
/// The record header bytes a version-2 checksum covers (everything before the checksum).
const CHECKED_HEADER_LEN: usize = 40;

/// Environment variable (a test hook): the journal writer fails every append after this many
/// records with ENOSPC, as a full disk does, where a small file system cannot be mounted.
pub const FAIL_AFTER_ENV: &str = "PREFHRL_TEST_JOURNAL_ENOSPC_AFTER";

/// Word-wise FNV-style checksum (detects a torn, zero-filled or bit-flipped record).
pub fn checksum(bytes: &[u8]) -> u64 {
    checksum_parts(&[bytes])
}

/// The checksum of several byte strings in a row, each folded word-wise (the record header's
/// 40 bytes are a whole number of words, so header + payload equals one pass over both).
fn checksum_parts(parts: &[&[u8]]) -> u64 {
    let total: usize = parts.iter().map(|p| p.len()).sum();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ total as u64;
    for bytes in parts {
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            let mut w = [0u8; 8];
            w.copy_from_slice(c);
            h = (h ^ u64::from_le_bytes(w)).wrapping_mul(0x0000_0100_0000_01b3).rotate_left(29);
        }
        for &b in chunks.remainder() {
            h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// The checksum a record stores: of its header's first 40 bytes, then its payload.
fn record_checksum(header: &[u8], payload: &[u8]) -> u64 {
    checksum_parts(&[&header[..CHECKED_HEADER_LEN], payload])
}

/// A journal that cannot be read at all.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("{path}: cannot read: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: not a prefhrl journal: {len} bytes, shorter than the {FILE_HEADER_LEN}-byte file header")]
    TooShort { path: String, len: usize },
    #[error("{path}: not a prefhrl journal: bad magic {found:?} at byte 0 (expected \"PHRLJRNL\")")]
    BadMagic { path: String, found: String },
    #[error(
        "{path}: journal version {found} (byte 8); this build reads version {VERSION} only{}",
        if *found == 1 { " (version 1 journals hold messages without a MAC field and unchecked record headers: read them with the release that wrote them)" } else { "" }
    )]
    Version { path: String, found: u32 },
}

/// What is wrong with the first record that is not intact.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DamageKind {
    /// The file ends inside the record (a writer killed mid-record, or a file cut short).
    Truncated { need: usize, have: usize },
    /// The record does not start with "RECD".
    BadRecordMagic { found: u32 },
    /// The record's topic number is none of the protocol's topics.
    UnknownTopic { found: u32 },
    /// The stored length exceeds the size of its topic's message.
    LengthTooLarge { topic: &'static str, len: usize, max: usize },
    /// The checksum (header fields and payload) does not match.
    BadChecksum { stored: u64, computed: u64 },
}

impl fmt::Display for DamageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DamageKind::Truncated { need, have } => {
                write!(f, "the record is cut short ({have} of its {need} bytes are in the file)")
            }
            DamageKind::BadRecordMagic { found } => {
                write!(f, "bad record magic {:?} (expected \"RECD\")", String::from_utf8_lossy(&found.to_le_bytes()))
            }
            DamageKind::UnknownTopic { found } => write!(f, "unknown topic number {found}"),
            DamageKind::LengthTooLarge { topic, len, max } => {
                write!(f, "stored length {len} exceeds the {max} bytes of a {topic} message")
            }
            DamageKind::BadChecksum { stored, computed } => {
                write!(f, "checksum mismatch (stored {stored:#018x}, computed {computed:#018x}): a header field or the payload was altered")
            }
        }
    }
}

/// Where a journal stops being intact, and what is lost from there on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// The journal file (empty when parsed from bytes).
    pub path: String,
    /// Byte offset of the first record that is not intact.
    pub offset: usize,
    pub kind: DamageKind,
    /// Bytes from `offset` to the end of the file: not used.
    pub lost_bytes: usize,
    /// Intact-looking records (magic, known topic, length, checksum) a scan finds among the lost
    /// bytes: messages that are in the file but after the damage.
    pub records_after: usize,
    /// Intact records before the damage (what `--salvage` uses).
    pub intact_records: usize,
    /// Total length of the file.
    pub file_len: usize,
}

impl Damage {
    /// True if this is only the record being written when the file was read (the file ends
    /// inside its last record and nothing intact follows): what a live journal or a writer
    /// killed mid-record shows.
    pub fn is_torn_tail(&self) -> bool {
        matches!(self.kind, DamageKind::Truncated { .. }) && self.records_after == 0
    }
}

impl fmt::Display for Damage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let file = if self.path.is_empty() { "journal".to_string() } else { self.path.clone() };
        write!(
            f,
            "{file}: damaged at byte {}: {}; lost: bytes {}..{} ({} bytes, {} intact-looking record{} among them); {} intact record{} before it",
            self.offset,
            self.kind,
            self.offset,
            self.file_len,
            self.lost_bytes,
            self.records_after,
            if self.records_after == 1 { "" } else { "s" },
            self.intact_records,
            if self.intact_records == 1 { "" } else { "s" },
        )
    }
}

impl std::error::Error for Damage {}

/// Appends records to a journal.
pub struct JournalWriter {
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
    records: u64,
    fail_after: Option<u64>,
}

fn fail_after_from_env() -> Option<u64> {
    std::env::var(FAIL_AFTER_ENV).ok().and_then(|v| v.parse().ok())
}

impl JournalWriter {
    /// Creates a new journal (fails if the file exists).
    pub fn create(path: &Path, run_id: u64) -> anyhow::Result<JournalWriter> {
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .with_context(|| format!("creating journal {}", path.display()))?;
        let mut h = Vec::with_capacity(FILE_HEADER_LEN);
        h.extend_from_slice(MAGIC);
        h.extend_from_slice(&VERSION.to_le_bytes());
        h.extend_from_slice(&(FILE_HEADER_LEN as u32).to_le_bytes());
        h.extend_from_slice(&run_id.to_le_bytes());
        h.extend_from_slice(&0u64.to_le_bytes());
        file.write_all(&h).with_context(|| format!("writing the header of {}", path.display()))?;
        Ok(JournalWriter { file, path: path.to_path_buf(), buf: Vec::new(), records: 0, fail_after: fail_after_from_env() })
    }

    /// Opens an existing journal of `run_id` to append to it (`supervisor resume`): the file
    /// is first cut to `intact_len` bytes (its intact prefix, as [`Journal::intact_len`] says),
    /// so new records follow the last intact one. Only the version this build writes is
    /// continued.
    pub fn append_to(path: &Path, run_id: u64, intact_len: usize) -> anyhow::Result<JournalWriter> {
        let journal = Journal::open(path)?;
        if journal.version() != VERSION {
            anyhow::bail!(
                "{}: journal version {}; this build continues only version {VERSION} journals (start a new run)",
                path.display(),
                journal.version()
            );
        }
        if journal.run_id() != run_id {
            anyhow::bail!("{}: journal of run {:016x}, not {run_id:016x}", path.display(), journal.run_id());
        }
        let file = OpenOptions::new().write(true).open(path).with_context(|| format!("opening journal {}", path.display()))?;
        file.set_len(intact_len as u64).with_context(|| format!("cutting {} to {intact_len} bytes", path.display()))?;
        let mut file = file;
        std::io::Seek::seek(&mut file, std::io::SeekFrom::End(0))?;
        Ok(JournalWriter { file, path: path.to_path_buf(), buf: Vec::new(), records: 0, fail_after: fail_after_from_env() })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records written by this writer.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Appends one record (one `write` call).
    pub fn append_raw(
        &mut self,
        topic: Topic,
        sender: u32,
        sequence: u64,
        episode: u64,
        receive_time_ns: u64,
        payload: &[u8],
    ) -> anyhow::Result<()> {
        if self.fail_after.is_some_and(|n| self.records >= n) {
            return Err(std::io::Error::from_raw_os_error(libc::ENOSPC))
                .with_context(|| format!("appending to {} (test hook {FAIL_AFTER_ENV})", self.path.display()));
        }
        let used = crate::mac::used_len(payload);
        let keep = (used.div_ceil(8) * 8).min(payload.len());
        let payload = &payload[..keep];
        let padded = payload.len().div_ceil(8) * 8;
        self.buf.clear();
        self.buf.reserve(RECORD_HEADER_LEN + padded);
        self.buf.extend_from_slice(&RECORD_MAGIC.to_le_bytes());
        self.buf.extend_from_slice(&(topic as u32).to_le_bytes());
        self.buf.extend_from_slice(&sender.to_le_bytes());
        self.buf.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        self.buf.extend_from_slice(&sequence.to_le_bytes());
        self.buf.extend_from_slice(&episode.to_le_bytes());
        self.buf.extend_from_slice(&receive_time_ns.to_le_bytes());
        let sum = record_checksum(&self.buf, payload);
        self.buf.extend_from_slice(&sum.to_le_bytes());
        self.buf.extend_from_slice(payload);
        self.buf.resize(RECORD_HEADER_LEN + padded, 0);
        self.file.write_all(&self.buf).with_context(|| format!("appending to {}", self.path.display()))?;
        self.records += 1;
        Ok(())
    }

    /// Appends a received message.
    pub fn append_input(&mut self, input: &Input<'_>, receive_time_ns: u64) -> anyhow::Result<()> {
        let h = input.header();
        self.append_raw(input.topic(), h.sender, h.sequence, h.episode, receive_time_ns, input.as_bytes())
    }

    /// Appends a message this process sent itself (e.g. the supervisor's run control).
    pub fn append_message<T: Message>(&mut self, msg: &T, receive_time_ns: u64) -> anyhow::Result<()> {
        let h = *msg.header();
        self.append_raw(T::TOPIC, h.sender, h.sequence, h.episode, receive_time_ns, as_bytes(msg))
    }

    /// Flushes to stable storage (called at the end of a run).
    pub fn sync(&mut self) -> anyhow::Result<()> {
        self.file.sync_all().with_context(|| format!("syncing {}", self.path.display()))?;
        Ok(())
    }
}

/// A journal read into memory (8-byte aligned).
pub struct Journal {
    words: Vec<u64>,
    len: usize,
    run_id: u64,
    version: u32,
    path: String,
    /// End of the intact prefix and the damage after it, found once when the journal is read.
    intact_len: usize,
    intact_records: usize,
    damage: Option<Damage>,
}

/// One journal record.
#[derive(Debug, Clone)]
pub struct Record<'a> {
    /// Byte offset of the record in the file.
    pub offset: usize,
    pub topic: Topic,
    pub sender: u32,
    pub sequence: u64,
    pub episode: u64,
    pub receive_time_ns: u64,
    /// The bytes as stored (trailing zeros trimmed).
    pub stored: &'a [u8],
    /// The payload padded back to its type's size, if it was trimmed.
    expanded: Option<Vec<u64>>,
}

impl<'a> Record<'a> {
    /// The payload at its full size, 8-byte aligned.
    pub fn payload(&self) -> &[u8] {
        match &self.expanded {
            // SAFETY: the Vec<u64> holds at least payload_size bytes.
            Some(v) => unsafe { std::slice::from_raw_parts(v.as_ptr() as *const u8, self.topic.payload_size()) },
            None => self.stored,
        }
    }

    /// The message, decoded in place (None if the length does not match the topic's type).
    pub fn input(&self) -> Option<Input<'_>> {
        Input::from_bytes(self.topic, self.payload())
    }

    pub fn sender_id(&self) -> Option<ProcessId> {
        ProcessId::from_u32(self.sender)
    }
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&b[o..o + 4]);
    u32::from_le_bytes(w)
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    let mut w = [0u8; 8];
    w.copy_from_slice(&b[o..o + 8]);
    u64::from_le_bytes(w)
}

/// A record that passed every check: (topic, stored payload length, padded length).
struct Checked {
    topic: Topic,
    len: usize,
    padded: usize,
}

/// Checks the record at `p`.
fn check_record(b: &[u8], p: usize) -> Result<Checked, DamageKind> {
    let have = b.len() - p;
    if have < RECORD_HEADER_LEN {
        // A header cut short: its own magic, if present, must still be right.
        if have >= 4 && u32_at(b, p) != RECORD_MAGIC {
            return Err(DamageKind::BadRecordMagic { found: u32_at(b, p) });
        }
        return Err(DamageKind::Truncated { need: RECORD_HEADER_LEN, have });
    }
    let magic = u32_at(b, p);
    if magic != RECORD_MAGIC {
        return Err(DamageKind::BadRecordMagic { found: magic });
    }
    let topic_no = u32_at(b, p + 4);
    let Some(topic) = Topic::from_u32(topic_no) else {
        return Err(DamageKind::UnknownTopic { found: topic_no });
    };
    let len = u32_at(b, p + 12) as usize;
    let max = topic.payload_size();
    if len > max {
        return Err(DamageKind::LengthTooLarge { topic: topic.name(), len, max });
    }
    let padded = len.div_ceil(8) * 8;
    if have < RECORD_HEADER_LEN + padded {
        return Err(DamageKind::Truncated { need: RECORD_HEADER_LEN + padded, have });
    }
    let start = p + RECORD_HEADER_LEN;
    let stored = u64_at(b, p + 40);
    let computed = record_checksum(&b[p..p + RECORD_HEADER_LEN], &b[start..start + len]);
    if stored != computed {
        return Err(DamageKind::BadChecksum { stored, computed });
    }
    Ok(Checked { topic, len, padded })
}

impl Journal {
    /// Reads a journal file. A file that is not a journal of a readable version is an error;
    /// damage inside it is not (see [`Self::damage`]): a growing journal's last record may be
    /// in the making.
    pub fn open(path: &Path) -> Result<Journal, JournalError> {
        let shown = path.display().to_string();
        let mut bytes = Vec::new();
        File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| JournalError::Io { path: shown.clone(), source })?;
        Journal::parse(&bytes, shown)
    }

    /// Reads a journal and fails on any damage unless `salvage` (then the intact prefix is used
    /// and the damage is returned beside it, for the caller to report).
    pub fn open_checked(path: &Path, salvage: bool) -> anyhow::Result<(Journal, Option<Damage>)> {
        let j = Journal::open(path)?;
        match j.damage().cloned() {
            Some(d) if !salvage => Err(anyhow::Error::new(d).context("the journal is damaged (`--salvage` uses its intact prefix)")),
            d => Ok((j, d)),
        }
    }

    /// Parses journal bytes (copied into an aligned buffer).
    pub fn from_bytes(bytes: &[u8]) -> Result<Journal, JournalError> {
        Journal::parse(bytes, String::new())
    }

    fn parse(bytes: &[u8], path: String) -> Result<Journal, JournalError> {
        let shown = || if path.is_empty() { "journal".to_string() } else { path.clone() };
        if bytes.len() < FILE_HEADER_LEN {
            return Err(JournalError::TooShort { path: shown(), len: bytes.len() });
        }
        if &bytes[..8] != MAGIC {
            return Err(JournalError::BadMagic { path: shown(), found: String::from_utf8_lossy(&bytes[..8]).into_owned() });
        }
        let version = u32_at(bytes, 8);
        if !(OLDEST_READABLE_VERSION..=VERSION).contains(&version) {
            return Err(JournalError::Version { path: shown(), found: version });
        }
        let run_id = u64_at(bytes, 16);
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        // SAFETY: the Vec<u64> has at least bytes.len() bytes; u8 has no alignment needs.
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), words.as_mut_ptr() as *mut u8, bytes.len());
        }
        let mut j = Journal { words, len: bytes.len(), run_id, version, path, intact_len: FILE_HEADER_LEN, intact_records: 0, damage: None };
        j.scan();
        Ok(j)
    }

    /// Walks the records once: the intact prefix, then the damage (if any) and a resynchronising
    /// scan of the rest for records that look intact.
    fn scan(&mut self) {
        let b = self.bytes();
        let mut p = FILE_HEADER_LEN;
        let mut n = 0;
        let mut damage = None;
        while p < b.len() {
            match check_record(b, p) {
                Ok(c) => {
                    let _ = c.topic;
                    p += RECORD_HEADER_LEN + c.padded;
                    n += 1;
                }
                Err(kind) => {
                    // Records start at multiples of 8: try every such offset after the damage.
                    let mut after = 0;
                    let mut q = p + 8;
                    while q + RECORD_HEADER_LEN <= b.len() {
                        if let Ok(c) = check_record(b, q) {
                            after += 1;
                            q += RECORD_HEADER_LEN + c.padded;
                        } else {
                            q += 8;
                        }
                    }
                    damage = Some(Damage {
                        path: self.path.clone(),
                        offset: p,
                        kind,
                        lost_bytes: b.len() - p,
                        records_after: after,
                        intact_records: n,
                        file_len: b.len(),
                    });
                    break;
                }
            }
        }
        self.intact_len = p.min(b.len());
        self.intact_records = n;
        self.damage = damage;
    }

    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    pub fn version(&self) -> u32 {
        self.version
    }

    /// The file's length in bytes.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.intact_records == 0
    }

    /// Length of the intact prefix (file header and every intact record before any damage).
    pub fn intact_len(&self) -> usize {
        self.intact_len
    }

    /// Number of intact records.
    pub fn intact_records(&self) -> usize {
        self.intact_records
    }

    /// The first record that is not intact, and what is lost after it; `None` for an intact
    /// journal.
    pub fn damage(&self) -> Option<&Damage> {
        self.damage.as_ref()
    }

    /// Ok for an intact journal, the damage otherwise.
    pub fn check(&self) -> Result<(), Damage> {
        match &self.damage {
            Some(d) => Err(d.clone()),
            None => Ok(()),
        }
    }

    fn bytes(&self) -> &[u8] {
        // SAFETY: words holds len initialised bytes.
        unsafe { std::slice::from_raw_parts(self.words.as_ptr() as *const u8, self.len) }
    }

    /// Iterates over the intact records (the prefix before any damage), in file order.
    pub fn records(&self) -> Records<'_> {
        Records { bytes: &self.bytes()[..self.intact_len], pos: FILE_HEADER_LEN }
    }

    /// True if the file ends in anything but intact records (see [`Self::damage`]).
    pub fn torn_tail(&self) -> bool {
        self.damage.is_some()
    }
}

/// The intact records of a journal.
pub struct Records<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Iterator for Records<'a> {
    type Item = Record<'a>;

    fn next(&mut self) -> Option<Record<'a>> {
        let b = self.bytes;
        let p = self.pos;
        if p >= b.len() {
            return None;
        }
        // The prefix was checked when the journal was read; check again (cheap) rather than
        // trust it.
        let Ok(Checked { topic, len, padded }) = check_record(b, p) else {
            self.pos = b.len();
            return None;
        };
        let start = p + RECORD_HEADER_LEN;
        let payload = &b[start..start + len];
        self.pos = start + padded;
        let full = topic.payload_size();
        let expanded = (len < full).then(|| {
            let mut v = vec![0u64; full.div_ceil(8)];
            // SAFETY: v has at least `full` > len bytes.
            unsafe { std::ptr::copy_nonoverlapping(payload.as_ptr(), v.as_mut_ptr() as *mut u8, len) };
            v
        });
        Some(Record {
            offset: p,
            topic,
            sender: u32_at(b, p + 8),
            sequence: u64_at(b, p + 16),
            episode: u64_at(b, p + 24),
            receive_time_ns: u64_at(b, p + 32),
            stored: payload,
            expanded,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_protocol::{Action, Outcome};

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("prefhrl-journal-{}-{name}", std::process::id()));
        let _ = std::fs::remove_file(&d);
        d
    }

    /// A journal of three records (Action, Outcome, Action); returns its bytes and the records'
    /// offsets.
    fn three_records(name: &str) -> (Vec<u8>, Vec<usize>) {
        let path = tmp(name);
        let mut w = JournalWriter::create(&path, 0xabc).unwrap();
        let mut a = Action::boxed_zeroed();
        a.header.topic = Topic::Action as u32;
        a.header.sequence = 4;
        a.header.episode = 2;
        a.omega[1] = 0.25;
        w.append_message(&*a, 11).unwrap();
        let mut o = Outcome::boxed_zeroed();
        o.header.topic = Topic::Outcome as u32;
        o.header.episode = 2;
        o.outcome[0] = 1.5;
        w.append_message(&*o, 12).unwrap();
        a.header.sequence = 5;
        a.header.episode = 3;
        w.append_message(&*a, 13).unwrap();
        drop(w);
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        let j = Journal::from_bytes(&bytes).unwrap();
        let offsets = j.records().map(|r| r.offset).collect();
        (bytes, offsets)
    }

    #[test]
    fn round_trip() {
        let (bytes, offsets) = three_records("rt");
        let j = Journal::from_bytes(&bytes).unwrap();
        assert_eq!(j.run_id(), 0xabc);
        assert_eq!(j.version(), VERSION);
        assert!(j.damage().is_none() && j.check().is_ok());
        let recs: Vec<_> = j.records().collect();
        assert_eq!(recs.len(), 3);
        assert_eq!(offsets.len(), 3);
        match recs[0].input() {
            Some(Input::Action(x)) => assert_eq!(x.omega[1], 0.25),
            other => panic!("{other:?}"),
        }
        assert_eq!((recs[0].sequence, recs[0].episode), (4, 2));
        assert_eq!(recs[1].receive_time_ns, 12);
        assert!(recs[1].stored.len() < size_of::<Outcome>(), "trailing zeros trimmed");
        assert_eq!(j.intact_len(), bytes.len());
    }

    /// Injected: the file cut in the middle of its last record's payload. Checked: two intact
    /// records, damage `Truncated` at the last record's offset, a torn tail, the bytes lost.
    #[test]
    fn truncated_mid_record_is_a_torn_tail() {
        let (bytes, off) = three_records("cut");
        let cut = off[2] + RECORD_HEADER_LEN + 4;
        let j = Journal::from_bytes(&bytes[..cut]).unwrap();
        assert_eq!(j.records().count(), 2);
        let d = j.damage().expect("damage");
        assert_eq!(d.offset, off[2]);
        assert!(matches!(d.kind, DamageKind::Truncated { have, .. } if have == RECORD_HEADER_LEN + 4), "{d}");
        assert!(d.is_torn_tail());
        assert_eq!((d.lost_bytes, d.intact_records, d.records_after), (RECORD_HEADER_LEN + 4, 2, 0));
        assert_eq!(j.intact_len(), off[2]);
        let msg = d.to_string();
        assert!(msg.contains(&format!("damaged at byte {}", off[2])) && msg.contains("cut short"), "{msg}");
        // Cut inside the record header too.
        let j = Journal::from_bytes(&bytes[..off[2] + 10]).unwrap();
        assert!(matches!(j.damage().unwrap().kind, DamageKind::Truncated { need: RECORD_HEADER_LEN, have: 10 }));
    }

    /// Injected: one flipped bit in a header field (the episode of the middle record), which
    /// version 1 did not cover. Checked: a checksum mismatch at that record, one intact record
    /// before it, the third found intact after it (not used), not a torn tail.
    #[test]
    fn flipped_header_byte_is_caught_by_the_checksum() {
        let (mut bytes, off) = three_records("hdr");
        bytes[off[1] + 24] ^= 0x01; // episode
        let j = Journal::from_bytes(&bytes).unwrap();
        let d = j.damage().expect("damage");
        assert_eq!(d.offset, off[1]);
        assert!(matches!(d.kind, DamageKind::BadChecksum { .. }), "{d}");
        assert_eq!((d.intact_records, d.records_after), (1, 1));
        assert!(!d.is_torn_tail());
        assert_eq!(j.records().count(), 1);
        assert!(d.to_string().contains("checksum mismatch"), "{d}");
        // The sender field too.
        let (mut bytes, off) = three_records("hdr2");
        bytes[off[1] + 8] ^= 0x02;
        assert!(matches!(Journal::from_bytes(&bytes).unwrap().damage().unwrap().kind, DamageKind::BadChecksum { .. }));
    }

    /// Injected: one flipped bit in a payload. Checked: checksum mismatch at that record.
    #[test]
    fn flipped_payload_byte_is_caught() {
        let (mut bytes, off) = three_records("pay");
        bytes[off[1] + RECORD_HEADER_LEN + 40] ^= 0x80;
        let j = Journal::from_bytes(&bytes).unwrap();
        let d = j.damage().expect("damage");
        assert_eq!((d.offset, d.intact_records), (off[1], 1));
        assert!(matches!(d.kind, DamageKind::BadChecksum { .. }), "{d}");
    }

    /// Injected: a huge stored length (0xfffffff0) in the middle record. Checked: named as a
    /// length beyond the topic's size, with the topic and its size, not as a short file.
    #[test]
    fn huge_length_is_named() {
        let (mut bytes, off) = three_records("len");
        bytes[off[1] + 12..off[1] + 16].copy_from_slice(&0xffff_fff0u32.to_le_bytes());
        let j = Journal::from_bytes(&bytes).unwrap();
        let d = j.damage().expect("damage");
        assert_eq!(d.offset, off[1]);
        assert_eq!(d.kind, DamageKind::LengthTooLarge { topic: "outcome", len: 0xffff_fff0, max: size_of::<Outcome>() });
        assert!(d.to_string().contains(&format!("exceeds the {} bytes of a outcome message", size_of::<Outcome>())), "{d}");
    }

    /// Injected: a record magic overwritten, an unknown topic number.
    #[test]
    fn bad_record_magic_and_unknown_topic_are_named() {
        let (mut bytes, off) = three_records("rmagic");
        bytes[off[1]..off[1] + 4].copy_from_slice(b"XXXX");
        let d = Journal::from_bytes(&bytes).unwrap().damage().cloned().unwrap();
        assert_eq!(d.kind, DamageKind::BadRecordMagic { found: u32::from_le_bytes(*b"XXXX") });
        assert!(d.to_string().contains("bad record magic \"XXXX\""), "{d}");
        let (mut bytes, off) = three_records("topic");
        bytes[off[2] + 4..off[2] + 8].copy_from_slice(&999u32.to_le_bytes());
        let d = Journal::from_bytes(&bytes).unwrap().damage().cloned().unwrap();
        assert_eq!((d.offset, d.kind.clone()), (off[2], DamageKind::UnknownTopic { found: 999 }));
    }

    /// Injected: a bad file magic, a future version, a file shorter than its header. Checked:
    /// refused with a message naming the file and the value.
    #[test]
    fn bad_magic_and_version_are_refused_naming_the_file() {
        let (bytes, _) = three_records("fmagic");
        let path = tmp("refused");
        let mut b = bytes.clone();
        b[..8].copy_from_slice(b"NOTAJRNL");
        std::fs::write(&path, &b).unwrap();
        let e = Journal::open(&path).err().expect("refused").to_string();
        assert!(e.contains(&path.display().to_string()) && e.contains("bad magic \"NOTAJRNL\""), "{e}");
        let mut b = bytes.clone();
        b[8..12].copy_from_slice(&7u32.to_le_bytes());
        std::fs::write(&path, &b).unwrap();
        let e = Journal::open(&path).err().expect("refused").to_string();
        assert!(e.contains(&path.display().to_string()) && e.contains("journal version 7") && e.contains("reads version 2 only"), "{e}");
        std::fs::write(&path, &bytes[..20]).unwrap();
        let e = Journal::open(&path).err().expect("refused").to_string();
        assert!(e.contains("20 bytes, shorter than"), "{e}");
        let _ = std::fs::remove_file(&path);
    }

    /// A version-1 journal is refused, saying why.
    #[test]
    fn version_1_is_refused() {
        let (mut bytes, _) = three_records("v1");
        bytes[8..12].copy_from_slice(&1u32.to_le_bytes());
        let e = Journal::from_bytes(&bytes).err().expect("refused").to_string();
        assert!(e.contains("journal version 1") && e.contains("without a MAC field"), "{e}");
    }

    /// `open_checked` refuses damage unless told to salvage; `append_to` cuts a torn tail and
    /// continues after the last intact record.
    #[test]
    fn checked_open_and_append_after_a_torn_tail() {
        let (bytes, off) = three_records("append");
        let path = tmp("append-file");
        std::fs::write(&path, &bytes[..off[2] + 20]).unwrap();
        let e = Journal::open_checked(&path, false).err().expect("refused").to_string();
        assert!(e.contains("--salvage"), "{e}");
        let (j, d) = Journal::open_checked(&path, true).unwrap();
        assert!(d.is_some());
        let mut w = JournalWriter::append_to(&path, 0xabc, j.intact_len()).unwrap();
        let mut a = Action::boxed_zeroed();
        a.header.sequence = 9;
        w.append_message(&*a, 99).unwrap();
        drop(w);
        let j = Journal::open(&path).unwrap();
        assert!(j.damage().is_none());
        let seqs: Vec<u64> = j.records().map(|r| r.sequence).collect();
        assert_eq!(seqs, vec![4, 0, 9]);
        assert!(JournalWriter::append_to(&path, 0xdef, j.intact_len()).is_err(), "another run's journal");
        let _ = std::fs::remove_file(&path);
    }

    /// The test hook fails appends after N records with ENOSPC.
    #[test]
    fn enospc_hook() {
        let path = tmp("enospc");
        let mut w = JournalWriter::create(&path, 1).unwrap();
        w.fail_after = Some(1);
        let a = Action::boxed_zeroed();
        w.append_message(&*a, 1).unwrap();
        let e = format!("{:#}", w.append_message(&*a, 2).unwrap_err());
        assert!(e.contains("No space left on device"), "{e}");
        let _ = std::fs::remove_file(&path);
    }
}
