//! Seeded mutation fuzzing of robot.toml text through the whole-file loader: every case ends in
//! a configuration or a named error, never a panic.
//!
//! `POURIT_FUZZ_CASES` (default 2000) sets the count.

#[path = "../../pourit-session/tests/support/rng.rs"]
mod rng;
use rng::Rng;

fn cases() -> usize {
    std::env::var("POURIT_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2000)
}

#[test]
fn mutated_configs_never_panic_the_loader() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/robot.toml")).unwrap();
    assert!(pourit_shell::config::parse(&text).is_ok());
    let bytes = text.as_bytes();
    let mut errors = 0usize;
    for case in 0..cases() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ (case as u64 + 3));
        let mutated = rng.mutate(bytes);
        let Ok(t) = std::str::from_utf8(&mutated) else { continue };
        if let Err(e) = pourit_shell::config::parse(t) {
            errors += 1;
            assert!(!e.to_string().is_empty());
        }
    }
    assert!(errors > 0);
}
