//! Zhang-Suen thinning equals scikit-image's `skeletonize(method="zhang")` pixel for pixel, on the
//! generated blobs and the real masks (fixtures made by `pourit-skeleton-fixtures`, checked
//! against scikit-image in CI by `pourit-skeleton-fixtures --check`).

mod common;

use common::{examples_dir, load_mask, repo_root, FRAMES};
use pourit_core::skeleton::Thinner;

#[test]
fn generated_blobs_match_scikit_image() {
    let dir = repo_root().join("tests/fixtures/skeleton");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("blob_") && n.ends_with(".png") && !n.ends_with("_skel.png"))
        .collect();
    names.sort();
    assert!(names.len() >= 50, "only {} fixtures in {}", names.len(), dir.display());
    let mut thinner = Thinner::default();
    let mut failures = Vec::new();
    for name in &names {
        let mask = load_mask(&dir.join(name));
        let expected = load_mask(&dir.join(name.replace(".png", "_skel.png")));
        let got = thinner.thin(&mask);
        let diff = got.data.iter().zip(&expected.data).filter(|(a, b)| a != b).count();
        if diff > 0 {
            failures.push(format!("{name}: {diff} pixels differ"));
        }
    }
    assert!(failures.is_empty(), "{} of {} differ:\n{}", failures.len(), names.len(), failures.join("\n"));
}

#[test]
fn real_masks_match_scikit_image() {
    let Some(ex) = examples_dir("real_masks_match_scikit_image") else { return };
    let fixtures = repo_root().join("tests/fixtures/skeleton");
    for frame in FRAMES {
        let mask = load_mask(&ex.join(format!("{frame}_mask.png")));
        let expected = load_mask(&fixtures.join(format!("real_{frame}_skel.png")));
        let got = Thinner::default().thin(&mask);
        assert!(expected.count() > 20, "{frame}: fixture skeleton too small");
        assert_eq!(got.data, expected.data, "{frame}: skeleton differs from scikit-image");
    }
}
