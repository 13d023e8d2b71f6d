//! Strangers are refused: a second `oracle synthetic --run DIR` started by hand on a running
//! run (the case: it used to be admitted and published its answers) has no run secret,
//! so every Preference it sends fails the MAC and is counted and dropped by the orm; the run
//! completes with exactly the calm run's episodes. (tests/fuzz.rs covers forged messages of
//! every type.) In attach mode an answer signed under the secret but not the run's attach token
//! is refused the same way.

use prefhrl_protocol::{Input, ProcessId, Topic};
use prefhrl_runtime::Journal;
use prefhrl_tests::*;
use std::process::{Command, Stdio};

#[test]
fn a_second_oracle_started_by_hand_is_refused() {
    let dir = temp_dir("stranger");
    let cfg = small_config(&dir, 150, "");
    let calm = calm_episodes(&cfg, 3, &dir.join("calm"));
    let run = dir.join("run");
    // The learner pauses 4 s at episode 20 (test hook), so the stranger has queries to answer
    // while the run is surely still going.
    let mut sup = spawn_supervisor(
        &["start", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap(), "--seed", "3"],
        &[(prefhrl_runtime::machine::FREEZE_ENV, "learner:20:4000")],
        &dir,
        "run",
    );
    let info = wait_run_info(&run);
    wait_until("a few outcomes", || outcomes_so_far(&run) >= 3);
    let stranger_log = dir.join("stranger.log");
    let mut stranger = Command::new(bin_dir().join("oracle"))
        .args(["synthetic", "--run"])
        .arg(&run)
        .env_remove(prefhrl_runtime::mac::SECRET_ENV)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&stranger_log).unwrap())
        .spawn()
        .expect("the stranger oracle");
    let status = wait_exit(&mut sup, "supervisor");
    let _ = stranger.kill();
    let _ = stranger.wait();
    assert!(status.success(), "{}", logged_stderr(&dir, "run"));

    let s = assert_complete_journal(&run, info.total_episodes);
    let orm_dropped = s.dropped.get("orm").copied().unwrap_or(0);
    assert!(orm_dropped > 0, "the stranger's answers must be counted as dropped by the orm");
    // Only the run's own oracle's answers are in the journal: one per query.
    let j = Journal::open(&run.join("journal.bin")).unwrap();
    let prefs: Vec<u64> = j
        .records()
        .filter(|r| r.topic == Topic::Preference)
        .filter_map(|r| match r.input() {
            Some(Input::Preference(p)) if p.header.sender == ProcessId::Oracle as u32 => Some(p.header.sequence),
            _ => None,
        })
        .collect();
    let queries = s.per_topic.get(&Topic::Query).copied().unwrap_or(0);
    assert_eq!(prefs.len(), queries, "one recorded answer per query");
    let log = std::fs::read_to_string(run.join("logs/orm.log")).unwrap();
    assert!(log.contains("bad MAC"), "the orm says why it dropped them");
    let stranger_text = std::fs::read_to_string(&stranger_log).unwrap_or_default();
    let trace = std::fs::read_to_string(run.join("trace/oracle.jsonl")).unwrap_or_default();
    assert!(stranger_text.contains("no run secret") || trace.contains("no run secret"), "the stranger is told: {stranger_text}");
    let got = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    assert_same_episodes(&got, &calm, "a stranger oracle answering too");
}

/// In attach mode the secret file alone does not admit an oracle: a Preference that answers a
/// real waiting query, signed under the run's secret (what an oracle that read the secret file
/// but was not given the token could sign), is refused and counted by the orm and the supervisor
/// and never reaches the journal; the oracle given the token then answers and the run completes.
#[test]
fn in_attach_mode_an_answer_signed_without_the_token_is_refused() {
    use prefhrl_protocol::{Header, Preference, as_bytes};
    let dir = temp_dir("stranger-token");
    let cfg = small_config(&dir, 10, "\n[orm]\nmax_pending_queries = 2\n\n[oracle]\nmode = \"attach\"\n");
    let run = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run, &[]);
    let info = wait_run_info(&run);
    let token = printed_token(|| supervisor_stderr(&run));
    let first_query = || {
        Journal::open(&run.join("journal.bin")).ok().and_then(|j| {
            j.records().find_map(|r| match r.input() {
                Some(Input::Query(q)) => Some((q.query_id, q.first, q.second, q.header.episode)),
                _ => None,
            })
        })
    };
    wait_until("a query waiting for an answer", || first_query().is_some());
    let (query_id, first, second, episode) = first_query().unwrap();
    {
        let secret = prefhrl_runtime::mac::RunSecret::load(&run).expect("the run's secret");
        let ipc = prefhrl_runtime::Ipc::open(info.run_id, "test-forger").expect("node");
        let mut p = ipc.publisher::<Preference>().expect("publisher on the run's preference service");
        p.publish_raw(|m: &mut Preference| {
            m.header = Header {
                run_id: info.run_id,
                episode,
                sequence: 0,
                send_time_ns: 0,
                sender: ProcessId::Oracle as u32,
                topic: Topic::Preference as u32,
                mac: 0,
            };
            m.query_id = query_id;
            m.winner = first;
            m.loser = second;
            m.header.mac = prefhrl_runtime::mac::mac(secret, as_bytes(&*m));
        })
        .unwrap();
        // Alive until the orm has counted it (a receiver connects on its next wake-up).
        wait_until("the orm counts the answer signed without the token", || read_journal(&run).dropped.get("orm").copied().unwrap_or(0) >= 1);
    }
    wait_until("the supervisor counts it", || run_info(&run).is_some_and(|i| i.refused_oracle >= 1));
    let prefs = |r: &std::path::Path| read_journal(r).per_topic.get(&Topic::Preference).copied().unwrap_or(0);
    assert_eq!(prefs(&run), 0, "the answer signed without the token reached the journal");

    let mut oracle = Command::new(bin_dir().join("oracle"))
        .args(["synthetic", "--run"])
        .arg(&run)
        .args(["--token", &token])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the oracle with the token");
    let status = wait_exit(&mut sup, "supervisor");
    let _ = oracle.kill();
    let _ = oracle.wait();
    assert!(status.success(), "{}", supervisor_stderr(&run));
    let s = assert_complete_journal(&run, info.total_episodes);
    let answers = s.per_topic.get(&Topic::Preference).copied().unwrap_or(0);
    assert!(answers > 0, "the oracle with the token answered nothing");
}
