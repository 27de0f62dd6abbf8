//! `pourit-cli publish` -> `pourit-cli record` over loopback Zenoh (tcp/127.0.0.1, multicast
//! scouting off): the recorded inputs are the session's, byte for byte with `--keep-stamps`, at
//! their capture stamps; `status` without a daemon says so and exits 1.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pourit_session::reader::read_session;
use pourit_session::topics;

fn cli() -> &'static str {
    env!("CARGO_BIN_EXE_pourit-cli")
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/sample/session.mcap")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("a free loopback port")
}

fn inputs(path: &Path) -> BTreeMap<&'static str, Vec<(u64, Vec<u8>)>> {
    let s = read_session(&std::fs::read(path).unwrap());
    assert!(s.read_error.is_none(), "{:?}", s.read_error);
    let mut out: BTreeMap<&'static str, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    for m in &s.messages {
        if let Some(t) = topics::Topic::INPUTS.iter().find(|t| t.name() == m.channel.topic) {
            out.entry(t.name()).or_default().push((m.log_time, m.data.clone()));
        }
    }
    out
}

#[test]
fn publish_then_record_round_trips_the_inputs() {
    let dir = std::env::temp_dir().join(format!("pourit-cli-net-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("live.mcap");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let mut rec = Command::new(cli())
        .args(["record", "--out", out.to_str().unwrap(), "--listen", &ep, "--no-multicast-scouting", "--duration", "12"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let t0 = Instant::now();
    let publ = Command::new(cli())
        .args(["publish", sample().to_str().unwrap(), "--keep-stamps", "--rate", "2", "--connect", &ep, "--no-multicast-scouting", "--warmup", "1"])
        .output()
        .unwrap();
    assert!(publ.status.success(), "{}", String::from_utf8_lossy(&publ.stderr));
    // 3 s of session at rate 2 after a 1 s warm-up.
    let took = t0.elapsed().as_secs_f64();
    assert!((2.3..6.0).contains(&took), "publish took {took} s");
    let status = rec.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(rec.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{err}");
    let original = inputs(&sample());
    let recorded = inputs(&out);
    // Every image and pose, identical bytes at the same capture stamps.
    for t in [topics::IMAGE, topics::SOURCE_POSE, topics::TARGET_POSE] {
        assert_eq!(recorded.get(t).map(Vec::len), original.get(t).map(Vec::len), "{t}: {err}");
        assert!(recorded[t] == original[t], "{t}: payloads differ");
    }
    // Calibration and hand-eye: the session's once plus the 1 s repeats.
    for t in [topics::CALIBRATION, topics::HAND_EYE] {
        let n = recorded.get(t).map_or(0, Vec::len);
        assert!((2..=4).contains(&n), "{t}: {n}");
        assert!(recorded[t].iter().all(|(_, d)| *d == original[t][0].1), "{t}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn status_without_a_daemon_exits_1() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let t0 = Instant::now();
    let o = Command::new(cli()).args(["status", "--listen", &ep, "--no-multicast-scouting", "--timeout-ms", "300"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no pourit-daemon answered on pourit/v1/robot1"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(t0.elapsed() < Duration::from_secs(10));
}
