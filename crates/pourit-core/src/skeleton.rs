//! Zhang-Suen thinning (T. Y. Zhang and C. Y. Suen, "A fast parallel algorithm for thinning
//! digital patterns", CACM 27(3), 1984; the paper's reference [40]).
//!
//! Each iteration has two parallel sub-passes; in each, every foreground pixel is classified from
//! its 8-neighbourhood and removed when the sub-pass's conditions hold, all decisions of a sub-pass
//! being taken on the image as it was at the start of that sub-pass. Iteration stops when neither
//! sub-pass removed a pixel. Pixels outside the image count as background.
//!
//! The decision table is built from the paper's conditions (2 <= B(P1) <= 6, A(P1) = 1, and the
//! sub-pass products P2·P4·P6 = P4·P6·P8 = 0 resp. P2·P4·P8 = P2·P6·P8 = 0), then adjusted in the
//! 25 neighbourhoods where scikit-image's `skeletonize(method="zhang")` — the implementation the
//! Python side of PourIt! uses — decides differently (it keeps some two-neighbour end pixels that
//! the textbook removes, and removes four "L corner" pixels the textbook keeps). With those
//! entries the output equals scikit-image pixel for pixel (tests/fixtures/skeleton).

use crate::mask::Mask;

/// Neighbour bit weights, as scikit-image orders them:
/// ```text
///   1   2   4        P9 P2 P3
/// 128   .   8        P8 P1 P4
///  64  32  16        P7 P6 P5
/// ```
const NW: u8 = 1;
const N: u8 = 2;
const NE: u8 = 4;
const E: u8 = 8;
const SE: u8 = 16;
const S: u8 = 32;
const SW: u8 = 64;
const W: u8 = 128;

/// Removal class of a neighbourhood: bit 0 = removable in sub-pass 1, bit 1 = in sub-pass 2.
fn textbook_class(code: u8) -> u8 {
    let bit = |b: u8| u32::from(code & b != 0);
    let (p2, p3, p4, p5, p6, p7, p8, p9) = (bit(N), bit(NE), bit(E), bit(SE), bit(S), bit(SW), bit(W), bit(NW));
    let ring = [p2, p3, p4, p5, p6, p7, p8, p9, p2];
    let b: u32 = ring[..8].iter().sum();
    let a = ring.windows(2).filter(|w| w[0] == 0 && w[1] == 1).count();
    if !(2..=6).contains(&b) || a != 1 {
        return 0;
    }
    let first = p2 * p4 * p6 == 0 && p4 * p6 * p8 == 0;
    let second = p2 * p4 * p8 == 0 && p2 * p6 * p8 == 0;
    u8::from(first) | (u8::from(second) << 1)
}

/// Neighbourhoods where scikit-image's table differs from the textbook conditions, with its class.
const SCIKIT_IMAGE_DEVIATIONS: [(u8, u8); 25] = [
    (3, 1), (6, 1), (10, 3), (11, 1), (12, 1), (14, 1), (24, 2), (26, 2), (40, 3), (48, 0),
    (56, 2), (96, 2), (104, 2), (108, 2), (129, 0), (130, 3), (131, 1), (134, 1), (160, 3),
    (161, 1), (176, 2), (192, 2), (194, 1), (198, 1), (224, 2),
];

/// The 256-entry decision table.
pub fn decision_table() -> [u8; 256] {
    let mut t = [0u8; 256];
    for (code, entry) in t.iter_mut().enumerate() {
        *entry = textbook_class(code as u8);
    }
    for (code, class) in SCIKIT_IMAGE_DEVIATIONS {
        t[code as usize] = class;
    }
    t
}

/// Reusable thinning state (buffers kept between frames so a frame allocates nothing new).
#[derive(Debug, Clone)]
pub struct Thinner {
    table: [u8; 256],
    padded: Vec<u8>,
    active: Vec<usize>,
    removals: Vec<usize>,
}

impl Default for Thinner {
    fn default() -> Self {
        Self { table: decision_table(), padded: Vec::new(), active: Vec::new(), removals: Vec::new() }
    }
}

impl Thinner {
    /// Thins `mask` to a one-pixel-wide skeleton.
    pub fn thin(&mut self, mask: &Mask) -> Mask {
        let mut out = Mask::empty(mask.width, mask.height);
        let Some((u_lo, v_lo, u_hi, v_hi)) = mask.bounding_box() else { return out };
        // Work on the bounding box plus a one-pixel background border.
        let (w, bw, bh) = (mask.width as usize, (u_hi - u_lo + 1) as usize, (v_hi - v_lo + 1) as usize);
        let pw = bw + 2;
        self.padded.clear();
        self.padded.resize(pw * (bh + 2), 0);
        self.active.clear();
        for y in 0..bh {
            let row = &mask.data[(v_lo as usize + y) * w + u_lo as usize..][..bw];
            for (x, &b) in row.iter().enumerate() {
                if b {
                    let i = (y + 1) * pw + x + 1;
                    self.padded[i] = 1;
                    self.active.push(i);
                }
            }
        }
        loop {
            let mut removed_any = false;
            for pass_bit in [1u8, 2u8] {
                self.removals.clear();
                let img = &self.padded;
                for &i in &self.active {
                    let code = img[i - pw - 1] * NW
                        + img[i - pw] * N
                        + img[i - pw + 1] * NE
                        + img[i + 1] * E
                        + img[i + pw + 1] * SE
                        + img[i + pw] * S
                        + img[i + pw - 1] * SW
                        + img[i - 1] * W;
                    if self.table[code as usize] & pass_bit != 0 {
                        self.removals.push(i);
                    }
                }
                if !self.removals.is_empty() {
                    removed_any = true;
                    for &i in &self.removals {
                        self.padded[i] = 0;
                    }
                    let padded = &self.padded;
                    self.active.retain(|&i| padded[i] != 0);
                }
            }
            if !removed_any {
                break;
            }
        }
        for &i in &self.active {
            let (y, x) = (i / pw - 1, i % pw - 1);
            out.data[(v_lo as usize + y) * w + u_lo as usize + x] = true;
        }
        out
    }
}

/// Convenience: thin once with a fresh [`Thinner`].
pub fn thin(mask: &Mask) -> Mask {
    Thinner::default().thin(mask)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn textbook_conditions_on_known_neighbourhoods() {
        // Isolated pixel and single neighbour (B < 2): kept.
        assert_eq!(textbook_class(0), 0);
        assert_eq!(textbook_class(N), 0);
        // Interior pixel (B = 8): kept.
        assert_eq!(textbook_class(255), 0);
        // South-east corner of a block (neighbours W, NW, N): P4 = P6 = 0 -> removable in both.
        assert_eq!(textbook_class(W | NW | N), 3);
        // Pixel on a top edge (neighbours W, SW, S, SE, E): P2 = 0, so sub-pass 1's products
        // P2P4P6 = 0 and P4P6P8 = 1 -> not in pass 1; pass 2: P2P4P8 = 0, P2P6P8 = 0 -> removable.
        assert_eq!(textbook_class(W | SW | S | SE | E), 2);
        // A bridge between two parts (A = 2): kept.
        assert_eq!(textbook_class(N | S), 0);
    }

    #[test]
    fn deviation_list_only_touches_deviating_entries() {
        for (code, class) in SCIKIT_IMAGE_DEVIATIONS {
            assert_ne!(textbook_class(code), class, "entry {code} is not a deviation");
        }
    }

    fn rect(w: u32, h: u32, u0: u32, v0: u32, u1: u32, v1: u32) -> Mask {
        let mut m = Mask::empty(w, h);
        for v in v0..v1 {
            for u in u0..u1 {
                m.data[(v * w + u) as usize] = true;
            }
        }
        m
    }

    #[test]
    fn thick_bar_thins_to_one_pixel_line() {
        let s = thin(&rect(40, 20, 5, 8, 35, 13));
        assert!(s.count() >= 20, "{}", s.count());
        // One pixel wide: no 2x2 block of skeleton pixels.
        for v in 0..19 {
            for u in 0..39 {
                assert!(!(s.get(u, v) && s.get(u + 1, v) && s.get(u, v + 1) && s.get(u + 1, v + 1)));
            }
        }
        // All on the bar's middle rows.
        for [u, v] in s.pixels() {
            assert!((9..=11).contains(&v) && (5..35).contains(&u), "({u},{v})");
        }
    }

    #[test]
    fn single_pixel_line_is_unchanged() {
        let m = rect(30, 5, 2, 2, 28, 3);
        assert_eq!(thin(&m), m);
    }

    #[test]
    fn empty_stays_empty_and_border_pixels_are_safe() {
        assert_eq!(thin(&Mask::empty(7, 3)).count(), 0);
        let full = rect(6, 6, 0, 0, 6, 6);
        let s = thin(&full);
        assert!(s.count() > 0);
    }

    #[test]
    fn scikit_image_docstring_example() {
        // The ellipse of skimage's skeletonize docstring thins to a vertical 4-pixel line at
        // column 4, rows 3..=6.
        let mut m = Mask::empty(9, 9);
        for x in 0..9i32 {
            for y in 0..9i32 {
                let inside = (1.0 / 3.0) * ((x - 4) as f64).powi(2) + ((y - 4) as f64).powi(2) < 9.0;
                m.data[(x * 9 + y) as usize] = inside; // X indexes rows, Y columns
            }
        }
        let s = thin(&m);
        let expected: Vec<[u32; 2]> = (3..=6).map(|v| [4, v]).collect();
        assert_eq!(s.pixels(), expected);
    }

    #[test]
    fn thinner_reuse_gives_same_result() {
        let mut t = Thinner::default();
        let a = rect(50, 50, 10, 10, 40, 30);
        let b = rect(20, 20, 2, 2, 18, 6);
        let sa = t.thin(&a);
        let _ = t.thin(&b);
        assert_eq!(t.thin(&a), sa);
    }
}
