//! Only the run's own processes take part: every message carries a MAC (SipHash-2-4 under a
//! per-run 128-bit secret) in `Header::mac`, set by [`crate::ipc::Pub::publish`] and checked
//! by the inbox before anything else (before validation and de-duplication, so a forged
//! sequence number cannot shadow a real message). A message with a wrong MAC — from a process
//! that is not one of the run's, or altered on the way — is counted in `dropped` and dropped.
//!
//! The secret: `supervisor start` draws it from /dev/urandom and keeps it in
//! `RUN_DIR/secret` (mode 0600; `resume` reads it there); children get it in the environment
//! ([`SECRET_ENV`]). A process started by hand gets it from that file only in attach mode (the
//! mode's purpose is a process from elsewhere, e.g. `oracle human`); otherwise it has none: its
//! messages are refused by everyone (a second `oracle synthetic` started on a run by mistake,
//! an injector, a process of another run). Against another process of the same user with read
//! access to the run directory this is no barrier (that user can read the file, or ptrace);
//! it keeps out strangers and mistakes, and catches bytes altered in transit.
//!
//! The attach token: in attach mode the oracle is a process a person starts, and it must
//! present the run's token ([`RunSecret::attach_token`], derived from the secret; `supervisor
//! start` prints it, `oracle … --token T` or [`TOKEN_ENV`] presents it; the web oracle's URL
//! carries the same token). Messages whose sender is the oracle are signed and checked under the
//! token ([`install_oracle_key`]) instead of the secret, so an oracle that has read the secret
//! file but was not given the token is refused by everyone as surely as a stranger.
//!
//! The MAC covers the message's bytes up to its last non-zero 8-byte word (messages are built
//! from zeroed samples; a Dataset's unused rows are not hashed) with the MAC field read as
//! zero, and the covered length.

use prefhrl_protocol::MAC_OFFSET;
use std::path::Path;
use std::sync::OnceLock;

/// Environment variable through which the supervisor hands its children the run's secret (32
/// hex digits).
pub const SECRET_ENV: &str = "PREFHRL_RUN_SECRET";
/// The file in the run directory that keeps the secret (mode 0600).
pub const SECRET_FILE: &str = "secret";
/// Environment variable an attached oracle may take the run's token from (instead of
/// `--token`).
pub const TOKEN_ENV: &str = "PREFHRL_ORACLE_TOKEN";

/// A run's secret: the two 64-bit SipHash keys.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct RunSecret(pub [u64; 2]);

impl std::fmt::Debug for RunSecret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RunSecret(…)")
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    #[error("{0}: cannot read the run's secret: {1}")]
    Io(String, std::io::Error),
    #[error("{what}: not a run secret (expected 32 hex digits)")]
    Malformed { what: String },
    #[error("cannot draw a run secret from /dev/urandom: {0}")]
    Random(std::io::Error),
}

impl RunSecret {
    /// 128 random bits.
    pub fn generate() -> Result<RunSecret, SecretError> {
        let mut b = [0u8; 16];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b))
            .map_err(SecretError::Random)?;
        let mut k = [0u8; 8];
        k.copy_from_slice(&b[..8]);
        let k0 = u64::from_le_bytes(k);
        k.copy_from_slice(&b[8..]);
        Ok(RunSecret([k0, u64::from_le_bytes(k)]))
    }

    pub fn to_hex(self) -> String {
        format!("{:016x}{:016x}", self.0[0], self.0[1])
    }

    pub fn from_hex(text: &str, what: &str) -> Result<RunSecret, SecretError> {
        let t = text.trim();
        let bad = || SecretError::Malformed { what: what.to_string() };
        if t.len() != 32 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad());
        }
        let k0 = u64::from_str_radix(&t[..16], 16).map_err(|_| bad())?;
        let k1 = u64::from_str_radix(&t[16..], 16).map_err(|_| bad())?;
        Ok(RunSecret([k0, k1]))
    }

    /// Writes `RUN_DIR/secret`, readable by its owner only.
    pub fn save(self, run_dir: &Path) -> std::io::Result<()> {
        use std::io::Write as _;
        use std::os::unix::fs::OpenOptionsExt as _;
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(run_dir.join(SECRET_FILE))?;
        f.write_all(self.to_hex().as_bytes())
    }

    /// Reads `RUN_DIR/secret`.
    pub fn load(run_dir: &Path) -> Result<RunSecret, SecretError> {
        let p = run_dir.join(SECRET_FILE);
        let text = std::fs::read_to_string(&p).map_err(|e| SecretError::Io(p.display().to_string(), e))?;
        RunSecret::from_hex(&text, &p.display().to_string())
    }

    /// The run's attach token: the key an attached oracle's messages are signed under (its hex
    /// form is what a person is given). Derived from the secret, so `resume` prints the same.
    pub fn attach_token(self) -> RunSecret {
        let derive = |label: &[u8]| {
            let mut h = SipHash::new(self.0);
            h.write(label);
            h.finish()
        };
        RunSecret([derive(b"prefhrl attach token, key 0"), derive(b"prefhrl attach token, key 1")])
    }

    /// From [`SECRET_ENV`], if set.
    pub fn from_env() -> Option<Result<RunSecret, SecretError>> {
        std::env::var(SECRET_ENV).ok().map(|v| RunSecret::from_hex(&v, SECRET_ENV))
    }
}

static SECRET: OnceLock<Option<RunSecret>> = OnceLock::new();

/// Sets this process's run secret (once, before its first publish or receipt). `None`: this
/// process signs nothing and checks nothing (the in-process runner, tools, strangers).
pub fn install(secret: Option<RunSecret>) {
    let _ = SECRET.set(secret);
}

/// This process's run secret, if any.
pub fn secret() -> Option<RunSecret> {
    SECRET.get().copied().flatten()
}

static ORACLE_KEY: OnceLock<Option<RunSecret>> = OnceLock::new();

/// Sets the key of the oracle's messages (once): in attach mode the run's attach token, for
/// every process of the run; `None` (synthetic mode): the oracle signs with the secret like
/// everyone else.
pub fn install_oracle_key(key: Option<RunSecret>) {
    let _ = ORACLE_KEY.set(key);
}

/// The key messages from `sender` are signed and checked under: the oracle key for the
/// oracle's messages when one is installed, the run secret otherwise.
pub fn key_for(sender: u32) -> Option<RunSecret> {
    if sender == prefhrl_protocol::ProcessId::Oracle as u32
        && let Some(k) = ORACLE_KEY.get().copied().flatten()
    {
        return Some(k);
    }
    secret()
}

/// The constant-time comparison of a presented token with the run's.
pub fn token_matches(presented: &str, token: RunSecret) -> bool {
    let want = token.to_hex();
    let got = presented.trim().to_ascii_lowercase();
    got.len() == want.len() && got.bytes().zip(want.bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
}

/// SipHash-2-4, streaming.
struct SipHash {
    v: [u64; 4],
    tail: u64,
    ntail: usize,
    len: usize,
}

impl SipHash {
    fn new(k: [u64; 2]) -> SipHash {
        SipHash {
            v: [k[0] ^ 0x736f_6d65_7073_6575, k[1] ^ 0x646f_7261_6e64_6f6d, k[0] ^ 0x6c79_6765_6e65_7261, k[1] ^ 0x7465_6462_7974_6573],
            tail: 0,
            ntail: 0,
            len: 0,
        }
    }

    #[inline]
    fn round(v: &mut [u64; 4]) {
        v[0] = v[0].wrapping_add(v[1]);
        v[1] = v[1].rotate_left(13) ^ v[0];
        v[0] = v[0].rotate_left(32);
        v[2] = v[2].wrapping_add(v[3]);
        v[3] = v[3].rotate_left(16) ^ v[2];
        v[0] = v[0].wrapping_add(v[3]);
        v[3] = v[3].rotate_left(21) ^ v[0];
        v[2] = v[2].wrapping_add(v[1]);
        v[1] = v[1].rotate_left(17) ^ v[2];
        v[2] = v[2].rotate_left(32);
    }

    #[inline]
    fn compress(&mut self, m: u64) {
        self.v[3] ^= m;
        Self::round(&mut self.v);
        Self::round(&mut self.v);
        self.v[0] ^= m;
    }

    fn write(&mut self, mut data: &[u8]) {
        self.len += data.len();
        while self.ntail != 0 && !data.is_empty() {
            self.tail |= (data[0] as u64) << (8 * self.ntail);
            self.ntail += 1;
            data = &data[1..];
            if self.ntail == 8 {
                let m = self.tail;
                self.compress(m);
                self.tail = 0;
                self.ntail = 0;
            }
        }
        let mut words = data.chunks_exact(8);
        for w in &mut words {
            let mut b = [0u8; 8];
            b.copy_from_slice(w);
            self.compress(u64::from_le_bytes(b));
        }
        for (i, &b) in words.remainder().iter().enumerate() {
            self.tail |= (b as u64) << (8 * i);
            self.ntail = i + 1;
        }
    }

    fn finish(mut self) -> u64 {
        let b = ((self.len as u64 & 0xff) << 56) | self.tail;
        self.compress(b);
        self.v[2] ^= 0xff;
        for _ in 0..4 {
            Self::round(&mut self.v);
        }
        self.v[0] ^ self.v[1] ^ self.v[2] ^ self.v[3]
    }
}

/// The length of `bytes` up to and including its last non-zero byte (scanned a word at a
/// time: a mostly empty Dataset is 393 KB of zeros).
pub fn used_len(bytes: &[u8]) -> usize {
    // SAFETY: any bytes are a valid u64; align_to splits off the unaligned ends.
    let (pre, mid, post) = unsafe { bytes.align_to::<u64>() };
    if let Some(i) = post.iter().rposition(|&b| b != 0) {
        return pre.len() + mid.len() * 8 + i + 1;
    }
    if let Some(i) = mid.iter().rposition(|&w| w != 0) {
        // Little endian: the highest non-zero byte of the word.
        let top = 7 - (u64::from_le(mid[i]).leading_zeros() / 8) as usize;
        return pre.len() + i * 8 + top + 1;
    }
    pre.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1)
}

/// The MAC of a whole message's bytes (`Header::mac` included in `bytes`, read as zero).
pub fn mac(secret: RunSecret, bytes: &[u8]) -> u64 {
    // Up to the last non-zero word, the header always.
    let used = used_len(bytes);
    let covered = (used.div_ceil(8) * 8).clamp(MAC_OFFSET + 8, bytes.len());
    let mut h = SipHash::new(secret.0);
    h.write(&(covered as u64).to_le_bytes());
    h.write(&bytes[..MAC_OFFSET]);
    h.write(&[0u8; 8]);
    h.write(&bytes[MAC_OFFSET + 8..covered]);
    h.finish()
}

/// The MAC field of a message's bytes.
pub fn stored_mac(bytes: &[u8]) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&bytes[MAC_OFFSET..MAC_OFFSET + 8]);
    u64::from_le_bytes(b)
}

/// True if `bytes`, a message from `sender`, carry the right MAC under the key of that sender
/// ([`key_for`]; always true without one).
pub fn verify(bytes: &[u8], sender: u32) -> bool {
    match key_for(sender) {
        Some(s) => stored_mac(bytes) == mac(s, bytes),
        None => true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_protocol::{Action, Message, Topic, as_bytes};

    /// The reference vector of the SipHash paper (key 00..0f, message 00..0e).
    #[test]
    fn siphash_2_4_reference_vector() {
        let k0 = u64::from_le_bytes([0, 1, 2, 3, 4, 5, 6, 7]);
        let k1 = u64::from_le_bytes([8, 9, 10, 11, 12, 13, 14, 15]);
        let msg: Vec<u8> = (0u8..15).collect();
        let mut h = SipHash::new([k0, k1]);
        h.write(&msg);
        assert_eq!(h.finish(), 0xa129_ca61_49be_45e5);
        // Streaming in odd pieces gives the same.
        let mut h = SipHash::new([k0, k1]);
        h.write(&msg[..3]);
        h.write(&msg[3..11]);
        h.write(&msg[11..]);
        assert_eq!(h.finish(), 0xa129_ca61_49be_45e5);
    }

    /// The MAC ignores its own field, changes with any covered bit and with the key.
    #[test]
    fn mac_covers_the_message_but_not_itself() {
        let s = RunSecret([1, 2]);
        let mut a = Action::boxed_zeroed();
        a.header.topic = Topic::Action as u32;
        a.header.episode = 3;
        a.omega[2] = 0.5;
        let m = mac(s, as_bytes(&*a));
        a.header.mac = m;
        assert_eq!(mac(s, as_bytes(&*a)), m, "the MAC field is read as zero");
        assert_eq!(stored_mac(as_bytes(&*a)), m);
        assert_ne!(mac(RunSecret([1, 3]), as_bytes(&*a)), m, "another key");
        let mut b = a.clone();
        b.header.episode = 4;
        assert_ne!(mac(s, as_bytes(&*b)), m, "a header field");
        let mut b = a.clone();
        b.omega[2] = 0.5000001;
        assert_ne!(mac(s, as_bytes(&*b)), m, "a payload field");
        let mut b = a.clone();
        b.omega[5] = 1e-300;
        assert_ne!(mac(s, as_bytes(&*b)), m, "a non-zero word past the old end");
    }

    #[test]
    fn used_len_agrees_with_a_byte_scan() {
        let slow = |b: &[u8]| b.iter().rposition(|&x| x != 0).map_or(0, |i| i + 1);
        let mut words = vec![0u64; 40];
        // SAFETY: a u64 buffer viewed as bytes.
        let bytes = unsafe { std::slice::from_raw_parts_mut(words.as_mut_ptr() as *mut u8, 320) };
        for start in 0..3 {
            for at in [None, Some(0), Some(5), Some(7), Some(8), Some(100), Some(316)] {
                bytes.fill(0);
                if let Some(a) = at {
                    bytes[a + start] = 0x80;
                }
                let b = &bytes[start..start + 317];
                assert_eq!(used_len(b), slow(b), "start {start}, at {at:?}");
            }
        }
    }

    #[test]
    fn the_attach_token_is_derived_and_checked() {
        let s = RunSecret([7, 8]);
        let t = s.attach_token();
        assert_eq!(t, RunSecret([7, 8]).attach_token(), "the same secret gives the same token (resume)");
        assert_ne!(t, s, "the token is not the secret");
        assert_ne!(t, RunSecret([7, 9]).attach_token());
        assert!(token_matches(&t.to_hex(), t));
        assert!(token_matches(&format!(" {} ", t.to_hex().to_ascii_uppercase()), t), "pasted with spaces, upper case");
        assert!(!token_matches(&RunSecret([7, 9]).attach_token().to_hex(), t));
        assert!(!token_matches(&t.to_hex()[..31], t));
        assert!(!token_matches("", t));
    }

    #[test]
    fn secret_hex_round_trip_and_refusal() {
        let s = RunSecret([0x0123_4567_89ab_cdef, 42]);
        assert_eq!(RunSecret::from_hex(&s.to_hex(), "x").unwrap(), s);
        assert!(RunSecret::from_hex("12zz", "the file").unwrap_err().to_string().contains("the file"));
        assert_eq!(format!("{s:?}"), "RunSecret(…)", "the secret is never printed");
    }
}
