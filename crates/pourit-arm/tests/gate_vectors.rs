//! The gate against the shared vectors (tests/fixtures/arm_gate_vectors.json), the same file the
//! Python gate (python/arm) is tested on: both give the same decision, order and nanosecond.

use pourit_arm::gate::{ClockMode, CommandGate, Decision, GateConfig, Mode, Offered, Order, Rejection, StopReason};
use pourit_arm::wire::hold_reason_name;
use serde_json::Value;

fn vectors() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/arm_gate_vectors.json");
    let text = std::fs::read_to_string(path).expect("the shared vectors file");
    serde_json::from_str(&text).expect("the vectors are JSON")
}

fn int(v: &Value, key: &str) -> i128 {
    let x = &v[key];
    x.as_i64().map(i128::from).or_else(|| x.as_u64().map(i128::from)).unwrap_or_else(|| panic!("{key} is not an integer: {x}"))
}

fn number(v: &Value) -> f64 {
    match v {
        Value::String(s) if s == "nan" => f64::NAN,
        Value::String(s) if s == "inf" => f64::INFINITY,
        Value::String(s) if s == "-inf" => f64::NEG_INFINITY,
        other => other.as_f64().unwrap_or_else(|| panic!("not a number: {other}")),
    }
}

fn hold_reason(name: &str) -> String {
    if name == "UNSPECIFIED" {
        hold_reason_name(0)
    } else {
        name.to_string()
    }
}

fn command(c: &Value) -> Offered {
    let mode = match c["mode"].as_str().expect("mode") {
        "TRACK" => Mode::Track,
        "HOLD" => Mode::Hold,
        "UNSPECIFIED" => Mode::Other(0),
        other => Mode::Other(other.strip_prefix("UNKNOWN_").and_then(|n| n.parse().ok()).unwrap_or_else(|| panic!("mode {other}"))),
    };
    let v = c["velocity"].as_array().expect("velocity");
    Offered {
        stamp_ns: int(c, "stamp_ns") as u64,
        deadline_ns: int(c, "deadline_ns") as u64,
        mode,
        hold_reason: hold_reason(c["hold_reason"].as_str().unwrap_or("UNSPECIFIED")),
        velocity: [number(&v[0]), number(&v[1])],
    }
}

fn rejection(name: &str) -> Rejection {
    *Rejection::ALL.iter().find(|r| r.name() == name).unwrap_or_else(|| panic!("unknown reason {name}"))
}

#[test]
fn every_shared_vector_gives_the_same_decisions_orders_and_counters() {
    let all = vectors();
    let scenarios = all["scenarios"].as_array().expect("scenarios");
    assert!(scenarios.len() >= 10, "the vectors file lost its scenarios");
    let mut steps_run = 0;
    for sc in scenarios {
        let name = sc["name"].as_str().expect("name");
        let cfg = &sc["config"];
        let clock: ClockMode = cfg["clock"].as_str().expect("clock").parse().expect("clock");
        let mut gate = CommandGate::new(GateConfig { clock, max_lifetime_ns: int(cfg, "max_lifetime_ms") as u64 * 1_000_000, drift_ppm: int(cfg, "drift_ppm") as u64 });
        for (i, step) in sc["steps"].as_array().expect("steps").iter().enumerate() {
            let at = format!("{name} step {i} ({})", step.get("note").and_then(Value::as_str).unwrap_or(""));
            let expect = &step["expect"];
            match step["op"].as_str().expect("op") {
                "offer" => {
                    let d = gate.offer(&command(&step["command"]), int(step, "now_ns"));
                    let want = expect["decision"].as_str().expect("decision");
                    let want = if want == "accepted" { Decision::Accepted } else { Decision::Rejected(rejection(want)) };
                    assert_eq!(d, want, "{at}");
                    if expect.get("local_deadline_ns").is_some() {
                        assert_eq!(gate.last_local_deadline_ns(), Some(int(expect, "local_deadline_ns")), "{at}: local deadline");
                    }
                }
                "daemon" => gate.daemon(step["alive"].as_bool().expect("alive"), int(step, "now_ns")),
                "poll" => {
                    let o = gate.poll(int(step, "now_ns"));
                    match expect["order"].as_str().expect("order") {
                        "move" => {
                            let v = expect["velocity"].as_array().expect("velocity");
                            assert_eq!(o, Order::Move { velocity: [number(&v[0]), number(&v[1])], until_ns: int(expect, "until_ns") }, "{at}");
                        }
                        "stop" => {
                            let want = match expect["reason"].as_str().expect("reason") {
                                "daemon_lost" => StopReason::DaemonLost,
                                "no_command" => StopReason::NoCommand,
                                "expired" => StopReason::Expired,
                                "hold" => StopReason::Hold(hold_reason(expect["hold_reason"].as_str().expect("hold_reason"))),
                                other => panic!("{at}: unknown stop reason {other}"),
                            };
                            assert_eq!(o, Order::Stop(want), "{at}");
                        }
                        other => panic!("{at}: unknown order {other}"),
                    }
                }
                "counters" => {
                    assert_eq!(gate.counts().accepted as i128, int(expect, "accepted"), "{at}: accepted");
                    let want = expect["rejected"].as_object().cloned().unwrap_or_default();
                    for r in Rejection::ALL {
                        let w = want.get(r.name()).and_then(Value::as_u64).unwrap_or(0);
                        assert_eq!(gate.counts().rejected.get(r.name()).copied().unwrap_or(0), w, "{at}: rejected {}", r.name());
                    }
                }
                other => panic!("{at}: unknown op {other}"),
            }
            steps_run += 1;
        }
    }
    assert!(steps_run > 100, "only {steps_run} steps");
}
