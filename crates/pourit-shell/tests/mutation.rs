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

/// One to four byte changes: a random byte, a flipped bit, four random bytes, or a truncation.
fn mutate(rng: &mut Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..1 + rng.below(4) {
        if b.is_empty() {
            break;
        }
        let at = rng.below(b.len());
        match rng.below(4) {
            0 => b[at] = rng.next() as u8,
            1 => b[at] ^= 1 << rng.below(8),
            2 => {
                for (j, x) in rng.next().to_be_bytes().iter().take(4).enumerate() {
                    if let Some(y) = b.get_mut(at + j) {
                        *y = *x;
                    }
                }
            }
            _ => b.truncate(at),
        }
    }
    b
}

#[test]
fn mutated_configs_never_panic_the_loader() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/robot.toml")).unwrap();
    assert!(pourit_shell::config::parse(&text).is_ok());
    let bytes = text.as_bytes();
    let mut errors = 0usize;
    for case in 0..cases() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ (case as u64 + 3));
        let mutated = mutate(&mut rng, bytes);
        let Ok(t) = std::str::from_utf8(&mutated) else { continue };
        if let Err(e) = pourit_shell::config::parse(t) {
            errors += 1;
            assert!(!e.to_string().is_empty());
        }
    }
    assert!(errors > 0);
}
