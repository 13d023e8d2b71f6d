//! The web oracle end to end: `oracle web --run DIR --token T` attached to a real run (the token
//! as `supervisor start` printed it; the page's URL carries the same).
//!
//! * A ball run and a grasp run, each answered by clicking (and one key press) in a real
//!   headless Chromium driven over WebDriver (chromedriver; both installed by
//!   `scripts/install_browser.sh`): the answers reach queries.csv; a request without the token
//!   is refused (403) and the server listens on 127.0.0.1 only; a second answer to a query is
//!   refused with a message. With `PREFHRL_ORACLE_SCREENSHOTS=DIR` the first query's page is
//!   saved as `DIR/ball.png` / `DIR/grasp.png` (how docs/oracle/ was made).
//! * Re-attaching after `kill -9` of the oracle mid-run (driven over plain HTTP, no browser): the
//!   new session asks no query answered before and loses none of the earlier answers.

use prefhrl_tests::*;
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).proxy(None).timeout_global(Some(Duration::from_secs(60))).build().into()
}

fn require_browser() {
    for p in [CHROMIUM, CHROMEDRIVER] {
        assert!(
            Path::new(p).is_file(),
            "{p} is missing: this test drives Debian's chromium through chromedriver; install both with scripts/install_browser.sh (apt-get install -y chromium chromium-driver)"
        );
    }
}

/// The run's supervisor; a test that fails stops it (SIGTERM: the orderly stop) on the way out.
struct Run(Child);

impl Drop for Run {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            signal(self.0.id(), libc::SIGTERM);
            let _ = self.0.wait();
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A running `oracle web`: its process and the printed URL.
struct WebOracle {
    child: Child,
    base: String,
    token: String,
    port: u16,
}

impl WebOracle {
    /// `oracle web --run RUN_DIR --token TOKEN` (the run's token, as `supervisor start` printed it).
    fn start(run_dir: &Path) -> WebOracle {
        let token = printed_token(|| supervisor_stderr(run_dir));
        let mut child = Command::new(bin_dir().join("oracle"))
            .args(["web", "--run"])
            .arg(run_dir)
            .args(["--token", &token])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("starting oracle web");
        let mut line = String::new();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        out.read_line(&mut line).expect("the URL line");
        // Keep reading what it prints (its final line) so that its stdout stays open.
        std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
        let url = line.trim().rsplit(' ').next().unwrap_or_default().to_string();
        let rest = url.strip_prefix("http://127.0.0.1:").unwrap_or_else(|| panic!("not a loopback URL: {line:?}"));
        let (port, url_token) = rest.split_once("/?token=").unwrap_or_else(|| panic!("no token in {line:?}"));
        assert_eq!(url_token, token, "the page's token is the run's");
        WebOracle { child, base: format!("http://127.0.0.1:{port}"), token, port: port.parse().unwrap() }
    }

    fn url(&self) -> String {
        format!("{}/?token={}", self.base, self.token)
    }

    fn state(&self) -> Value {
        let mut r = agent().get(&format!("{}/state?token={}", self.base, self.token)).call().expect("GET /state");
        assert_eq!(r.status().as_u16(), 200);
        r.body_mut().read_json().expect("state JSON")
    }

    /// POST /answer: (HTTP status, message).
    fn answer(&self, query_id: u64, answer: &str) -> (u16, String) {
        let mut r = agent()
            .post(&format!("{}/answer?token={}", self.base, self.token))
            .send_json(json!({"query_id": query_id, "answer": answer}))
            .expect("POST /answer");
        let status = r.status().as_u16();
        let v: Value = r.body_mut().read_json().expect("answer JSON");
        (status, v["message"].as_str().unwrap_or_default().to_string())
    }
}

impl Drop for WebOracle {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A WebDriver session on a headless Chromium (the W3C protocol over HTTP).
struct Browser {
    driver: Child,
    base: String,
    session: String,
    _profile: PathBuf,
}

impl Browser {
    fn start(profile: PathBuf) -> Browser {
        require_browser();
        let port = free_port();
        let driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting chromedriver");
        let base = format!("http://127.0.0.1:{port}");
        let mut b = Browser { driver, base, session: String::new(), _profile: profile.clone() };
        wait_until("chromedriver ready", || agent().get(&format!("{}/status", b.base)).call().is_ok_and(|r| r.status().as_u16() == 200));
        let _ = std::fs::remove_dir_all(&profile);
        std::fs::create_dir_all(&profile).unwrap();
        let caps = json!({"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": CHROMIUM,
            "args": ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                     "--disable-background-networking", "--disable-component-update", "--disable-sync",
                     "--disable-dev-shm-usage", "--window-size=1380,1050", format!("--user-data-dir={}", profile.display())]
        }}}});
        let v = b.call("POST", "/session", Some(caps));
        b.session = v["sessionId"].as_str().unwrap_or_else(|| panic!("no session: {v}")).to_string();
        b
    }

    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let url = format!("{}{path}", self.base);
        let a = agent();
        let mut r = match method {
            "GET" => a.get(&url).call(),
            "DELETE" => a.delete(&url).call(),
            _ => a.post(&url).send_json(body.unwrap_or(json!({}))),
        }
        .unwrap_or_else(|e| panic!("WebDriver {method} {path}: {e}"));
        let status = r.status().as_u16();
        let v: Value = r.body_mut().read_json().unwrap_or(Value::Null);
        assert!(status == 200, "WebDriver {method} {path}: HTTP {status}: {v}");
        v["value"].clone()
    }

    fn s(&self, path: &str) -> String {
        format!("/session/{}{path}", self.session)
    }

    fn goto(&self, url: &str) {
        self.call("POST", &self.s("/url"), Some(json!({"url": url})));
    }

    fn exec(&self, script: &str) -> Value {
        self.call("POST", &self.s("/execute/sync"), Some(json!({"script": script, "args": []})))
    }

    fn click(&self, css: &str) {
        let e = self.call("POST", &self.s("/element"), Some(json!({"using": "css selector", "value": css})));
        let id = e.as_object().and_then(|o| o.values().next()).and_then(Value::as_str).unwrap_or_else(|| panic!("no element {css}: {e}")).to_string();
        self.call("POST", &self.s(&format!("/element/{id}/click")), Some(json!({})));
    }

    fn key(&self, k: &str) {
        let actions = json!({"actions": [{"type": "key", "id": "keyboard", "actions": [{"type": "keyDown", "value": k}, {"type": "keyUp", "value": k}]}]});
        self.call("POST", &self.s("/actions"), Some(actions));
    }

    /// The page's query id on screen (None: no query shown).
    fn shown_query(&self) -> Option<u64> {
        self.exec("return document.getElementById('query').hidden ? '' : document.getElementById('query').dataset.queryId;")
            .as_str()
            .and_then(|s| s.parse().ok())
    }

    fn screenshot(&self, path: &Path) {
        let v = self.call("GET", &self.s("/screenshot"), None);
        let png = base64_decode(v.as_str().expect("base64 PNG"));
        assert!(png.starts_with(b"\x89PNG"), "not a PNG");
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, png).unwrap();
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = agent().delete(&format!("{}/session/{}", self.base, self.session)).call();
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let bytes: Vec<u8> = s.bytes().filter(|c| !c.is_ascii_whitespace() && *c != b'=').collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let v: u32 = chunk.iter().enumerate().map(|(i, &c)| u32::from(val(c)) << (18 - 6 * i)).sum();
        out.extend_from_slice(&v.to_be_bytes()[1..chunk.len()]);
    }
    out
}

/// queries.csv: query_id → (winner, loser, skipped).
fn answers_in_csv(run_dir: &Path) -> BTreeMap<u64, (String, String, String)> {
    let csv = std::fs::read_to_string(run_dir.join("queries.csv")).expect("queries.csv");
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect::<Vec<_>>())
        .map(|r| (r[0].parse().unwrap(), (r[5].clone(), r[6].clone(), r[7].clone())))
        .collect()
}

/// The listening sockets on `port` in /proc/net/tcp{,6}: (local address hex, is IPv6).
fn listeners(port: u16) -> Vec<(String, bool)> {
    let mut v = Vec::new();
    for (file, v6) in [("/proc/net/tcp", false), ("/proc/net/tcp6", true)] {
        let text = std::fs::read_to_string(file).unwrap_or_default();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let (Some(local), Some(state)) = (f.get(1), f.get(3)) else { continue };
            let Some((addr, p)) = local.split_once(':') else { continue };
            if *state == "0A" && u16::from_str_radix(p, 16).ok() == Some(port) {
                v.push((addr.to_string(), v6));
            }
        }
    }
    v
}

fn check_token_and_loopback(web: &WebOracle) {
    for path in ["/", "/state", "/answer", "/nothing-here", "/?token=wrong"] {
        let r = agent().get(&format!("{}{path}", web.base)).call().expect("request without the token");
        assert_eq!(r.status().as_u16(), 403, "{path} without the token must be refused");
    }
    let r = agent().post(&format!("{}/answer", web.base)).send_json(json!({"query_id": 1, "answer": "a"})).unwrap();
    assert_eq!(r.status().as_u16(), 403, "an answer without the token must be refused");
    let r = agent().get(&web.url()).call().unwrap();
    assert_eq!(r.status().as_u16(), 200, "the page with the token");
    let l = listeners(web.port);
    assert_eq!(l, vec![("0100007F".to_string(), false)], "port {} must listen on 127.0.0.1 only: {l:?}", web.port);
}

/// Answers every query the page shows until the supervisor exits: 1st click A, 2nd key B,
/// 3rd click Skip, then click A or B by turns. Returns the answers given (query id → "a"/"b"/"s").
fn answer_by_page(b: &Browser, web: &WebOracle, sup: &mut Child, screenshot: Option<PathBuf>) -> BTreeMap<u64, &'static str> {
    let mut given: BTreeMap<u64, &'static str> = BTreeMap::new();
    let mut shot = screenshot;
    let end = Instant::now() + LIVENESS;
    loop {
        assert!(Instant::now() < end, "the run did not end");
        if sup.try_wait().unwrap().is_some() {
            break;
        }
        let Some(id) = b.shown_query().filter(|id| !given.contains_key(id)) else {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        };
        // Both rollouts drawn before the person answers.
        let drawn = b.exec("return document.querySelectorAll('#side-a svg polygon').length > 0 && document.querySelectorAll('#side-b svg polygon').length > 0;");
        if drawn != json!(true) {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        if let Some(path) = shot.take() {
            b.screenshot(&path);
        }
        let n = given.len();
        let answer = match n {
            0 => "a",
            1 => "b",
            2 => "s",
            _ if n % 2 == 1 => "b",
            _ => "a",
        };
        if n == 1 {
            b.key("b");
        } else {
            b.click(&format!("#answer-{answer}"));
        }
        given.insert(id, answer);
        let message = || b.exec("return document.getElementById('message').textContent;").as_str().unwrap_or_default().to_string();
        let mut run_over = false;
        wait_until("the page takes the answer", || {
            run_over = sup.try_wait().unwrap().is_some();
            b.shown_query() != Some(id) || message().contains(&format!("query {id}")) || run_over
        });
        if run_over && !message().contains(&format!("query {id}")) {
            // The run ended (it needed no more answers) before this one was taken.
            given.remove(&id);
        }
        if n == 0 {
            // A second answer to the same query (say, from a second tab) is refused, with a message.
            let (status, msg) = web.answer(id, "b");
            assert_eq!(status, 409, "{msg}");
            assert!(msg.contains("already answered"), "{msg}");
        }
    }
    given
}

fn check_answers_reached_the_run(run_dir: &Path, given: &BTreeMap<u64, &'static str>) {
    let csv = answers_in_csv(run_dir);
    let journal_queries = std::fs::read_to_string(run_dir.join("queries.csv")).unwrap();
    for (id, a) in given {
        let (w, l, s) = csv.get(id).unwrap_or_else(|| panic!("query {id} not in queries.csv:\n{journal_queries}"));
        match *a {
            "s" => assert_eq!(s, "1", "query {id} skipped"),
            _ => {
                assert_eq!(s, "0", "query {id}");
                // The query's first outcome is its own episode (= id): A wins → winner = id.
                let first_won = w.parse::<u64>().unwrap() == *id;
                assert_eq!(first_won, *a == "a", "query {id}: answer {a}, winner {w}, loser {l}");
            }
        }
    }
}

fn screenshot_path(name: &str) -> Option<PathBuf> {
    std::env::var_os("PREFHRL_ORACLE_SCREENSHOTS").map(|d| PathBuf::from(d).join(name))
}

/// Starts the run of `cfg` in attach mode, `oracle web` and a headless browser on its page,
/// checks the token and the loopback binding, answers by the page until the run ends (a
/// screenshot named `shot` when asked for), and checks that the answers reached the run.
fn answer_a_run_in_the_browser(dir: &std::path::Path, cfg: &std::path::Path, shot: &str) {
    let run_dir = dir.join("run");
    let mut run = Run(start_supervisor(cfg, &run_dir, &[]));
    let sup = &mut run.0;
    wait_run_info(&run_dir);
    let web = WebOracle::start(&run_dir);
    check_token_and_loopback(&web);
    let b = Browser::start(dir.join("chromium-profile"));
    b.goto(&web.url());
    let given = answer_by_page(&b, &web, sup, screenshot_path(shot));
    let status = wait_exit(sup, "supervisor");
    assert!(status.success(), "{}", supervisor_stderr(&run_dir));
    assert!(given.len() >= 4, "only {} queries answered: {given:?}", given.len());
    check_answers_reached_the_run(&run_dir, &given);
}

#[test]
fn a_person_answers_a_ball_run_on_the_web_page_in_a_real_browser() {
    require_browser();
    let dir = temp_dir("oracle-web-ball");
    let cfg = small_config(&dir, 6, "\n[orm]\nmax_pending_queries = 2\n\n[oracle]\nmode = \"attach\"\n");
    answer_a_run_in_the_browser(&dir, &cfg, "ball.png");
}

#[test]
fn a_person_answers_a_grasp_run_on_the_web_page() {
    require_browser();
    let dir = temp_dir("oracle-web-grasp");
    let grasp = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/grasp.toml");
    let text = std::fs::read_to_string(grasp).unwrap()
        .replace("rollouts = 250", "rollouts = 2")
        .replace("demonstrations_per_type = 12", "demonstrations_per_type = 2")
        .replace("max_pending_queries = 0", "max_pending_queries = 2")
        .replace("mode = \"synthetic\"", "mode = \"attach\"")
        .replace("runs_dir = \"runs\"", &format!("runs_dir = \"{}\"", dir.join("runs").display()))
        + "\n[supervisor]\nprogress_bar = false\nheartbeat_interval_ms = 50\nheartbeat_timeout_ms = 60000\nstop_grace_ms = 2000\nrestart_backoff_ms = 50\n";
    let cfg = dir.join("grasp.toml");
    std::fs::write(&cfg, text).unwrap();
    answer_a_run_in_the_browser(&dir, &cfg, "grasp.png");
}

#[test]
fn an_oracle_reattached_after_kill_9_asks_nothing_answered_and_loses_nothing() {
    let dir = temp_dir("oracle-resume");
    let cfg = small_config(&dir, 8, "\n[orm]\nmax_pending_queries = 2\n\n[oracle]\nmode = \"attach\"\n");
    let run_dir = dir.join("run");
    let mut run = Run(start_supervisor(&cfg, &run_dir, &[]));
    let sup = &mut run.0;
    wait_run_info(&run_dir);

    // Session 1: three answers, then kill -9 right after the third was acknowledged.
    let mut first = WebOracle::start(&run_dir);
    let mut given: BTreeMap<u64, (u64, u64)> = BTreeMap::new();
    while given.len() < 3 {
        let s = first.state();
        let Some(q) = s["query"].as_object() else {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        };
        let id = q["query_id"].as_u64().unwrap();
        let (a, b) = (q["sides"][0]["episode"].as_u64().unwrap(), q["sides"][1]["episode"].as_u64().unwrap());
        let (status, msg) = first.answer(id, if given.len() % 2 == 0 { "a" } else { "b" });
        assert_eq!(status, 200, "{msg}");
        given.insert(id, if given.len() % 2 == 0 { (a, b) } else { (b, a) });
    }
    first.child.kill().unwrap();
    first.child.wait().unwrap();
    assert!(sup.try_wait().unwrap().is_none(), "the run goes on without an oracle");

    // Session 2: asks only what is unanswered; a second answer to an earlier query is refused.
    let second = WebOracle::start(&run_dir);
    // One oracle at a time: a third one while the second is attached is turned away.
    wait_until("the second oracle's heartbeat in the journal", || {
        prefhrl_runtime::Journal::open(&run_dir.join("journal.bin")).is_ok_and(|j| {
            j.records().any(|r| matches!(r.input(), Some(prefhrl_protocol::Input::Heartbeat(h)) if h.pid == second.child.id()))
        })
    });
    let third = Command::new(bin_dir().join("oracle"))
        .args(["web", "--run"])
        .arg(&run_dir)
        .args(["--token", &second.token])
        .output()
        .expect("a third oracle");
    let why = String::from_utf8_lossy(&third.stderr);
    assert_eq!(third.status.code(), Some(2), "{why}");
    assert!(why.contains(&format!("another oracle (pid {}) is attached", second.child.id())), "{why}");
    let mut asked_again = BTreeSet::new();
    let mut later: BTreeMap<u64, (u64, u64)> = BTreeMap::new();
    let mut refused_checked = false;
    let end = Instant::now() + LIVENESS;
    while sup.try_wait().unwrap().is_none() {
        assert!(Instant::now() < end, "the run did not end");
        let s = second.state();
        if !refused_checked {
            assert!(s["queries_answered"].as_u64().unwrap() >= 3, "the earlier answers are known: {s}");
            let (id, _) = given.iter().next().unwrap();
            let (status, msg) = second.answer(*id, "b");
            assert_eq!(status, 409, "{msg}");
            assert!(msg.contains("already answered") && msg.contains("earlier session"), "{msg}");
            refused_checked = true;
        }
        let Some(q) = s["query"].as_object() else {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        };
        let id = q["query_id"].as_u64().unwrap();
        if given.contains_key(&id) {
            asked_again.insert(id);
        }
        let (a, b) = (q["sides"][0]["episode"].as_u64().unwrap(), q["sides"][1]["episode"].as_u64().unwrap());
        let (status, msg) = second.answer(id, "a");
        if status == 200 {
            later.insert(id, (a, b));
        } else {
            // The run may end between the state and the answer (the oracle stops with it);
            // nothing else refuses.
            assert!(status == 503 && msg.contains("oracle stopped"), "answer to query {id} refused: {status} {msg}");
            break;
        }
    }
    assert!(wait_exit(sup, "supervisor").success(), "{}", supervisor_stderr(&run_dir));
    assert!(asked_again.is_empty(), "queries answered before the kill were asked again: {asked_again:?}");
    assert!(!later.is_empty(), "the second session answered nothing");
    let csv = answers_in_csv(&run_dir);
    for (id, (w, l)) in given.iter().chain(&later) {
        let row = csv.get(id).unwrap_or_else(|| panic!("answer to query {id} lost: {csv:?}"));
        assert_eq!((row.0.parse::<u64>().unwrap(), row.1.parse::<u64>().unwrap(), row.2.as_str()), (*w, *l, "0"), "query {id}");
    }
    // Each answer once in the journal, from the oracle: nothing answered twice.
    let j = prefhrl_runtime::Journal::open(&run_dir.join("journal.bin")).unwrap();
    let mut per_query: BTreeMap<u64, usize> = BTreeMap::new();
    for r in j.records() {
        if let Some(prefhrl_protocol::Input::Preference(p)) = r.input() {
            *per_query.entry(p.query_id).or_default() += 1;
        }
    }
    assert!(per_query.values().all(|&n| n == 1), "a query answered twice: {per_query:?}");
    assert_eq!(per_query.len(), given.len() + later.len());
}
