//! The run's journal: an append-only file `runs/<run-id>/journal.bin`.
//!
//! Layout (little endian):
//! ```text
//! file header, 32 bytes: magic "PHRLJRNL" | version u32 | header_len u32 | run_id u64 | 0 u64
//! record header, 48 bytes:
//!   magic u32 "RECD" | topic u32 | sender u32 | payload_len u32
//!   sequence u64 | episode u64 | receive_time_ns u64 | checksum u64 (of the payload)
//! payload: payload_len bytes, then zero padding to a multiple of 8
//! ```
//! Every record is written with one `write` call on an unbuffered file, so once `append`
//! returns the bytes are in the kernel (a crash of the writer loses at most the record being
//! written). The reader stops at the first record that is incomplete or whose checksum does not
//! match (a torn tail) and reports it as [`Journal::torn_tail`].
//!
//! Payloads start at 8-byte aligned offsets of an 8-byte aligned buffer, so
//! [`prefhrl_protocol::Input::from_bytes`] decodes them in place.
//!
//! Trailing zero bytes of a payload are not stored (`payload_len` is the stored length, a
//! multiple of 8): messages are built from all-zero samples, so a Dataset with 30 of its 2048
//! rows in use takes 4 KB instead of 400 KB. The reader pads such a payload back to the size of
//! its topic's type (`Record::payload` is then an owned, aligned copy).

use anyhow::{Context, bail};
use prefhrl_protocol::{Input, Message, ProcessId, Topic, as_bytes};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8; 8] = b"PHRLJRNL";
pub const VERSION: u32 = 1;
pub const FILE_HEADER_LEN: usize = 32;
pub const RECORD_MAGIC: u32 = u32::from_le_bytes(*b"RECD");
pub const RECORD_HEADER_LEN: usize = 48;

/// Word-wise FNV-style checksum of a payload (detects a torn or zero-filled tail).
pub fn checksum(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ bytes.len() as u64;
    let mut chunks = bytes.chunks_exact(8);
    for c in &mut chunks {
        let w = u64::from_le_bytes(c.try_into().unwrap());
        h = (h ^ w).wrapping_mul(0x0000_0100_0000_01b3).rotate_left(29);
    }
    for &b in chunks.remainder() {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Appends records to a journal.
pub struct JournalWriter {
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
    records: u64,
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
        file.write_all(&h)?;
        Ok(JournalWriter { file, path: path.to_path_buf(), buf: Vec::new(), records: 0 })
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
        let used = payload.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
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
        self.buf.extend_from_slice(&checksum(payload).to_le_bytes());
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
        self.file.sync_all()?;
        Ok(())
    }
}

/// A journal read into memory (8-byte aligned).
pub struct Journal {
    words: Vec<u64>,
    len: usize,
    run_id: u64,
    version: u32,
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

impl Journal {
    /// Reads a journal file (it may be growing: a torn last record is ignored).
    pub fn open(path: &Path) -> anyhow::Result<Journal> {
        let mut file = File::open(path).with_context(|| format!("opening journal {}", path.display()))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)?;
        Journal::from_bytes(&bytes).with_context(|| format!("reading journal {}", path.display()))
    }

    /// Parses journal bytes (copied into an aligned buffer).
    pub fn from_bytes(bytes: &[u8]) -> anyhow::Result<Journal> {
        if bytes.len() < FILE_HEADER_LEN || &bytes[..8] != MAGIC {
            bail!("not a prefhrl journal (bad magic or shorter than its header)");
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        if version != VERSION {
            bail!("journal version {version}, this build reads version {VERSION}");
        }
        let run_id = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        // SAFETY: the Vec<u64> has at least bytes.len() bytes; u8 has no alignment needs.
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), words.as_mut_ptr() as *mut u8, bytes.len());
        }
        Ok(Journal { words, len: bytes.len(), run_id, version })
    }

    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    pub fn version(&self) -> u32 {
        self.version
    }

    fn bytes(&self) -> &[u8] {
        // SAFETY: words holds len initialised bytes.
        unsafe { std::slice::from_raw_parts(self.words.as_ptr() as *const u8, self.len) }
    }

    /// Iterates over the complete, intact records, in file order.
    pub fn records(&self) -> Records<'_> {
        Records { bytes: self.bytes(), pos: FILE_HEADER_LEN, torn: false }
    }

    /// True if the file ends in an incomplete or corrupt record (ignored by [`Self::records`]).
    pub fn torn_tail(&self) -> bool {
        let mut r = self.records();
        for _ in &mut r {}
        r.torn
    }
}

pub struct Records<'a> {
    bytes: &'a [u8],
    pos: usize,
    torn: bool,
}

impl<'a> Iterator for Records<'a> {
    type Item = Record<'a>;

    fn next(&mut self) -> Option<Record<'a>> {
        let b = self.bytes;
        let p = self.pos;
        if p >= b.len() {
            return None;
        }
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
        if b.len() - p < RECORD_HEADER_LEN || u32_at(p) != RECORD_MAGIC {
            self.torn = true;
            self.pos = b.len();
            return None;
        }
        let topic = Topic::from_u32(u32_at(p + 4));
        let sender = u32_at(p + 8);
        let len = u32_at(p + 12) as usize;
        let padded = len.div_ceil(8) * 8;
        let start = p + RECORD_HEADER_LEN;
        if b.len() - start < padded {
            self.torn = true;
            self.pos = b.len();
            return None;
        }
        let payload = &b[start..start + len];
        if checksum(payload) != u64_at(p + 40) || topic.is_none() {
            self.torn = true;
            self.pos = b.len();
            return None;
        }
        self.pos = start + padded;
        let topic = topic.unwrap();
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
            sender,
            sequence: u64_at(p + 16),
            episode: u64_at(p + 24),
            receive_time_ns: u64_at(p + 32),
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

    #[test]
    fn round_trip_and_torn_tail() {
        let path = tmp("rt");
        let mut w = JournalWriter::create(&path, 0xabc).unwrap();
        let mut a = Action::boxed_zeroed();
        a.header.topic = Topic::Action as u32;
        a.header.sequence = 4;
        a.header.episode = 2;
        a.omega[1] = 0.25;
        w.append_message(&*a, 11).unwrap();
        let mut o = Outcome::boxed_zeroed();
        o.header.topic = Topic::Outcome as u32;
        o.outcome[0] = 1.5;
        w.append_message(&*o, 12).unwrap();
        drop(w);

        let j = Journal::open(&path).unwrap();
        assert_eq!(j.run_id(), 0xabc);
        let recs: Vec<_> = j.records().collect();
        assert_eq!(recs.len(), 2);
        assert!(!j.torn_tail());
        match recs[0].input() {
            Some(Input::Action(x)) => assert_eq!(x, &*a),
            other => panic!("{other:?}"),
        }
        assert_eq!(recs[0].sequence, 4);
        assert_eq!(recs[1].receive_time_ns, 12);

        // Tear the last record: cut it in the middle, then zero-fill its tail.
        let bytes = std::fs::read(&path).unwrap();
        assert!(recs[1].stored.len() < size_of::<Outcome>(), "trailing zeros trimmed");
        let cut = recs[1].offset + RECORD_HEADER_LEN + recs[1].stored.len() / 2;
        let j2 = Journal::from_bytes(&bytes[..cut]).unwrap();
        assert_eq!(j2.records().count(), 1);
        assert!(j2.torn_tail());
        let mut zeroed = bytes.clone();
        for b in &mut zeroed[recs[1].offset + RECORD_HEADER_LEN..] {
            *b = 0;
        }
        let j3 = Journal::from_bytes(&zeroed).unwrap();
        assert_eq!(j3.records().count(), 1);
        assert!(j3.torn_tail());
        let _ = std::fs::remove_file(&path);
    }
}
