//! Journal damage is never silent. One short real run, then for each kind of damage a copy of
//! its directory with that damage injected: `supervisor status`, `inspect` and `report` name
//! the file, the byte offset and what is wrong, and exit 1; with `--salvage` they use the
//! intact prefix (status and inspect still name the damage) and exit 0. A bad file magic or
//! version cannot be salvaged: refused naming the value. A trace file with random bytes makes
//! inspect fail naming that file.

use prefhrl_runtime::Journal;
use prefhrl_runtime::journal::RECORD_HEADER_LEN;
use prefhrl_tests::*;
use std::path::{Path, PathBuf};

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// (code, stdout, stderr) of `supervisor ARGS…`.
fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o = supervisor(args);
    (o.status.code(), String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

struct Case {
    name: &'static str,
    /// Mutates the journal bytes; returns the offset the messages must name (None: a file-level
    /// refusal) and a phrase of the expected message.
    inject: fn(&mut Vec<u8>, &[usize]) -> (Option<usize>, &'static str),
}

#[test]
fn damaged_journals_are_named_by_status_inspect_and_report() {
    let dir = temp_dir("journal-damage");
    let cfg = small_config(&dir, 10, "");
    let calm = dir.join("calm");
    let mut sup = start_supervisor(&cfg, &calm, &[]);
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "{}", supervisor_stderr(&calm));
    let offsets: Vec<usize> = Journal::open(&calm.join("journal.bin")).unwrap().records().map(|r| r.offset).collect();
    assert!(offsets.len() > 20);
    let (code, _, err) = run(&["status", calm.to_str().unwrap()]);
    assert_eq!(code, Some(0), "an intact run's status: {err}");

    let cases = [
        Case { name: "truncated mid-record", inject: |b, o| {
            let at = o[o.len() - 1];
            b.truncate(at + RECORD_HEADER_LEN / 2);
            (Some(at), "cut short")
        } },
        Case { name: "flipped byte in a record header (episode)", inject: |b, o| {
            let at = o[o.len() / 2];
            b[at + 24] ^= 0x04;
            (Some(at), "checksum mismatch")
        } },
        Case { name: "flipped byte in a payload", inject: |b, o| {
            let at = o[o.len() / 3];
            b[at + RECORD_HEADER_LEN + 3] ^= 0x40;
            (Some(at), "checksum mismatch")
        } },
        Case { name: "huge length", inject: |b, o| {
            let at = o[o.len() / 2];
            b[at + 12..at + 16].copy_from_slice(&0x7fff_fff8u32.to_le_bytes());
            (Some(at), "stored length 2147483640 exceeds")
        } },
        Case { name: "bad file magic", inject: |b, _| {
            b[..8].copy_from_slice(b"GARBAGE!");
            (None, "bad magic \"GARBAGE!\"")
        } },
        Case { name: "bad version", inject: |b, _| {
            b[8..12].copy_from_slice(&99u32.to_le_bytes());
            (None, "journal version 99")
        } },
    ];
    for (i, case) in cases.iter().enumerate() {
        let d: PathBuf = dir.join(format!("case{i}"));
        copy_dir(&calm, &d);
        let jpath = d.join("journal.bin");
        let mut bytes = std::fs::read(&jpath).unwrap();
        let (offset, phrase) = (case.inject)(&mut bytes, &offsets);
        std::fs::write(&jpath, &bytes).unwrap();
        let ds = d.to_str().unwrap();
        let file = jpath.display().to_string();
        let named = |text: &str| {
            text.contains(&file)
                && text.contains(phrase)
                && offset.is_none_or(|o| text.contains(&format!("damaged at byte {o}")) && text.contains("lost: bytes"))
        };
        for cmd in [vec!["status", ds], vec!["inspect", ds], vec!["report", ds, "--out", &format!("{ds}/plots")]] {
            let (code, out, err) = run(&cmd);
            assert_eq!(code, Some(1), "{}: `{}` must exit 1\n{out}\n{err}", case.name, cmd[0]);
            assert!(named(&err), "{}: `{}` must name {file}, the offset {offset:?} and {phrase:?}:\n{err}", case.name, cmd[0]);
            let mut salvage = cmd.clone();
            salvage.push("--salvage");
            let (code, out, err) = run(&salvage);
            if offset.is_some() {
                assert_eq!(code, Some(0), "{}: `{} --salvage` uses the intact prefix\n{out}\n{err}", case.name, cmd[0]);
                assert!(named(&format!("{out}{err}")), "{}: `{} --salvage` still names the damage:\n{out}\n{err}", case.name, cmd[0]);
            } else {
                assert_eq!(code, Some(1), "{}: a journal of another format cannot be salvaged\n{err}", case.name);
                assert!(named(&err), "{}: {err}", case.name);
            }
        }
    }

    // A trace file with random bytes: inspect names it.
    let d = dir.join("bad-trace");
    copy_dir(&calm, &d);
    let trace = d.join("trace").join("orm.json");
    let mut bytes = std::fs::read(&trace).unwrap();
    let mid = bytes.len() / 2;
    let mut x: u32 = 0x9e37_79b9;
    for b in &mut bytes[mid..mid + 64] {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        *b = (x & 0xff) as u8 | 0x80;
    }
    std::fs::write(&trace, &bytes).unwrap();
    let (code, _, err) = run(&["inspect", d.to_str().unwrap()]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains(&trace.display().to_string()) && err.contains("damaged"), "inspect must name the damaged trace file: {err}");
}
