//! A picture a person reads at a glance: the CAM heat map blended on the image, the mask contour,
//! the stream polyline coloured along its length, the neck, the lowest point, the landing point and
//! the target mouth, and a caption with the classifier probability and the distance to the mouth.
//! Pure raster drawing on an RGB buffer.

use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_hollow_circle_mut, draw_line_segment_mut};
use nalgebra::Point3;

use crate::frames::Calibration;
use crate::pipeline::FrameOutput;

/// Weight of the heat map in the blend.
pub const HEAT_ALPHA: f32 = 0.45;

/// The "jet" colour map on [0, 1].
#[inline]
pub fn jet(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    // `(255 x).round()` without the libm call (a third of the CAM picture's cost): for y >= 0,
    // y + 0.5 is exact in f64 and truncation is its floor, so this is f32::round exactly.
    let f = |x: f32| ((255.0 * x.clamp(0.0, 1.0)) as f64 + 0.5) as u8;
    [f(1.5 - (4.0 * t - 3.0).abs()), f(1.5 - (4.0 * t - 2.0).abs()), f(1.5 - (4.0 * t - 1.0).abs())]
}

/// Colour along the polyline: green at the neck through yellow to red at the end.
fn along(t: f32) -> Rgb<u8> {
    let t = t.clamp(0.0, 1.0);
    if t < 0.5 {
        Rgb([(510.0 * t) as u8, 220, 40])
    } else {
        Rgb([255, (220.0 * (2.0 - 2.0 * t)) as u8, 40])
    }
}

fn thick_segment(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), colour: Rgb<u8>, radius: i32) {
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            if dx * dx + dy * dy <= radius * radius {
                draw_line_segment_mut(img, (a.0 + dx as f32, a.1 + dy as f32), (b.0 + dx as f32, b.1 + dy as f32), colour);
            }
        }
    }
}

fn marker(img: &mut RgbImage, uv: [f64; 2], colour: Rgb<u8>, r: i32) {
    let c = (uv[0].round() as i32, uv[1].round() as i32);
    draw_filled_circle_mut(img, c, r + 1, Rgb([0, 0, 0]));
    draw_filled_circle_mut(img, c, r, colour);
}

/// Draws the overlay of one processed frame onto a copy of `image`.
pub fn draw(image: &RgbImage, out: &FrameOutput, calibration: &Calibration) -> RgbImage {
    let mut img = image.clone();
    let (w, h) = img.dimensions();
    // Heat map.
    if let Some(cam) = &out.image_cam() {
        if (cam.width, cam.height) == (w, h) {
            for (i, p) in img.pixels_mut().enumerate() {
                // Outside the network's crop the CAM is exactly 0: leave the picture as it is.
                if cam.values[i] == 0.0 {
                    continue;
                }
                let c = jet(cam.values[i]);
                for (channel, heat) in p.0.iter_mut().zip(c) {
                    // f32::round of a non-negative value, without the libm call (see `jet`).
                    *channel = (((1.0 - HEAT_ALPHA) * *channel as f32 + HEAT_ALPHA * heat as f32) as f64 + 0.5) as u8;
                }
            }
        }
    }
    // Mask contour: mask pixels with a 4-neighbour outside the mask.
    let m = &out.mask.mask;
    if (m.width, m.height) == (w, h) {
        for v in 0..h {
            for u in 0..w {
                if !m.get(u, v) {
                    continue;
                }
                let edge = u == 0 || v == 0 || u + 1 == w || v + 1 == h || !m.get(u - 1, v) || !m.get(u + 1, v) || !m.get(u, v - 1) || !m.get(u, v + 1);
                if edge {
                    img.put_pixel(u, v, Rgb([255, 255, 255]));
                }
            }
        }
    }
    // Polyline coloured along its length.
    if let Some(line) = &out.polyline {
        let n = line.vertices_px.len().max(2) - 1;
        for (i, seg) in line.vertices_px.windows(2).enumerate() {
            let (a, b) = ((seg[0][0] as f32, seg[0][1] as f32), (seg[1][0] as f32, seg[1][1] as f32));
            thick_segment(&mut img, a, b, Rgb([0, 0, 0]), 3);
            thick_segment(&mut img, a, b, along(i as f32 / n as f32), 2);
        }
    }
    let project_base = |p: [f64; 3]| -> Option<[f64; 2]> {
        let pc = calibration.base_from_camera.inverse() * Point3::from(p);
        calibration.intrinsics.project(&pc).map(|uv| [uv.x, uv.y])
    };
    let fb = &out.feedback;
    // Target mouth: its rim circle (horizontal, base frame) and centre.
    if let Some(c) = fb.mouth_center_base {
        let r = fb_mouth_radius(out);
        let ring: Vec<[f64; 2]> = (0..=32)
            .filter_map(|k| {
                let a = k as f64 / 32.0 * std::f64::consts::TAU;
                project_base([c[0] + r * a.cos(), c[1] + r * a.sin(), c[2]])
            })
            .collect();
        for s in ring.windows(2) {
            thick_segment(&mut img, (s[0][0] as f32, s[0][1] as f32), (s[1][0] as f32, s[1][1] as f32), Rgb([60, 255, 60]), 1);
        }
        if let Some(uv) = project_base(c) {
            marker(&mut img, uv, Rgb([60, 255, 60]), 3);
        }
    }
    if let Some(neck) = out.neck_uv {
        marker(&mut img, neck, Rgb([60, 140, 255]), 4);
    }
    if let Some(low) = fb.lowest_point_base.and_then(project_base) {
        marker(&mut img, low, Rgb([255, 230, 0]), 4);
    }
    if let Some(land) = fb.landing_point_base.and_then(project_base) {
        let c = (land[0].round() as i32, land[1].round() as i32);
        draw_hollow_circle_mut(&mut img, c, 7, Rgb([0, 0, 0]));
        draw_hollow_circle_mut(&mut img, c, 6, Rgb([255, 40, 40]));
        thick_segment(&mut img, (c.0 as f32 - 8.0, c.1 as f32), (c.0 as f32 + 8.0, c.1 as f32), Rgb([255, 40, 40]), 1);
        thick_segment(&mut img, (c.0 as f32, c.1 as f32 - 8.0), (c.0 as f32, c.1 as f32 + 8.0), Rgb([255, 40, 40]), 1);
    }
    // Caption.
    let mut lines = vec![format!("P LIQUID {:.2}", out.liquid_probability)];
    match (fb.distance_m, fb.inside_mouth) {
        (Some(d), Some(inside)) => lines.push(format!("DIST {:.1} CM {}", d * 100.0, if inside { "IN" } else { "OUT" })),
        _ => lines.push(match fb.invalid_reason {
            Some(r) => format!("NO DIST: {}", r.name().to_uppercase()),
            None => "NO DIST".to_string(),
        }),
    }
    lines.push(format!("CMD {}", match out.command.mode {
        crate::control::CommandMode::Track => format!("{:+.1} {:+.1} CM/S", out.command.velocity_base_xy[0] * 100.0, out.command.velocity_base_xy[1] * 100.0),
        crate::control::CommandMode::Hold => "HOLD".to_string(),
    }));
    let scale = if w >= 400 { 2 } else { 1 };
    for (i, l) in lines.iter().enumerate() {
        draw_text(&mut img, 6, 6 + i as i32 * (9 * scale as i32), l, scale);
    }
    img
}

/// The mouth radius used for the feedback (kept on the output so overlays need no parameters).
fn fb_mouth_radius(out: &FrameOutput) -> f64 {
    out.mouth_radius_m
}

/// 5x7 glyphs, one byte per row, bit 4 = leftmost column.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        _ => [0x00; 7],
    }
}

/// Draws upper-case text with a black outline at (x, y), `scale` pixels per font pixel.
pub fn draw_text(img: &mut RgbImage, x: i32, y: i32, text: &str, scale: u32) {
    let s = scale as i32;
    let (w, h) = (img.width() as i32, img.height() as i32);
    let mut put = |px: i32, py: i32, c: Rgb<u8>| {
        if px >= 0 && py >= 0 && px < w && py < h {
            img.put_pixel(px as u32, py as u32, c);
        }
    };
    for (pass, colour) in [(0, Rgb([0u8, 0, 0])), (1, Rgb([255u8, 255, 255]))] {
        for (i, ch) in text.to_uppercase().chars().enumerate() {
            let g = glyph(ch);
            let gx = x + i as i32 * 6 * s;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) == 0 {
                        continue;
                    }
                    for dy in 0..s {
                        for dx in 0..s {
                            let (px, py) = (gx + col * s + dx, y + row as i32 * s + dy);
                            if pass == 0 {
                                for (ox, oy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
                                    put(px + ox, py + oy, colour);
                                }
                            } else {
                                put(px, py, colour);
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jet_rounds_as_f32_round_does() {
        let reference = |t: f32| {
            let t = t.clamp(0.0, 1.0);
            let f = |x: f32| (255.0 * x.clamp(0.0, 1.0)).round() as u8;
            [f(1.5 - (4.0 * t - 3.0).abs()), f(1.5 - (4.0 * t - 2.0).abs()), f(1.5 - (4.0 * t - 1.0).abs())]
        };
        // Every f32 from 0 to 1 a CAM value can take near the colour map's breakpoints, and a dense grid.
        let mut t = 0.0f32;
        while t <= 1.0 {
            assert_eq!(jet(t), reference(t), "t = {t}");
            t += 1.0 / 262_144.0;
        }
        for k in 0..=2040u32 {
            // 255 x = k / 8 lands on every half-integer: the rounding ties.
            let x = k as f32 / 2040.0;
            for t in [(x + 3.0 - 1.5) / 4.0, (x + 2.0 - 1.5) / 4.0, (x + 1.0 - 1.5) / 4.0, (1.5 - x + 1.0) / 4.0] {
                let t = f32::from_bits(t.to_bits());
                for u in [t, f32::from_bits(t.to_bits().wrapping_add(1)), f32::from_bits(t.to_bits().saturating_sub(1))] {
                    assert_eq!(jet(u), reference(u), "t = {u}");
                }
            }
        }
    }

    #[test]
    fn jet_endpoints() {
        assert_eq!(jet(0.0), [0, 0, 128]);
        assert_eq!(jet(1.0), [128, 0, 0]);
        assert_eq!(jet(0.5), [128, 255, 128]);
    }

    #[test]
    fn text_is_drawn_white_on_black() {
        let mut img = RgbImage::from_pixel(40, 12, Rgb([100, 100, 100]));
        draw_text(&mut img, 1, 2, "1", 1);
        // The "1" glyph's stem is column 2 of the glyph at x = 1: pixel (3, 3) is white.
        assert_eq!(img.get_pixel(3, 3), &Rgb([255, 255, 255]));
        assert_eq!(img.get_pixel(1, 3).0, [0, 0, 0]); // outline left of the "1"s top serif (0x0C: columns 1-2)
        assert_eq!(img.get_pixel(30, 10), &Rgb([100, 100, 100]));
    }
}
