//! The fuzzers' seeded generator (xorshift64*): every failing case is reproducible from its
//! number. Shared by the session, runtime, shell and ROS 2 mutation tests.

pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }

    /// One to four byte changes: a random byte, a flipped bit, four random bytes, or a truncation
    /// (the runtime's and the shell's mutation; sessions use their own, with length fields).
    #[allow(dead_code)]
    pub fn mutate(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut b = bytes.to_vec();
        for _ in 0..1 + self.below(4) {
            if b.is_empty() {
                break;
            }
            let at = self.below(b.len());
            match self.below(4) {
                0 => b[at] = self.next() as u8,
                1 => b[at] ^= 1 << self.below(8),
                2 => {
                    for (j, x) in self.next().to_be_bytes().iter().take(4).enumerate() {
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
}
