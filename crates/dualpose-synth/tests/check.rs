//! The data check and skip-and-count on a generated CAMERA-style set with one planted defect of
//! each kind: the check reports exactly those, preparation under `stop` fails on the first frame
//! that cannot be read, and under `skip` finishes and lists them.

use std::path::{Path, PathBuf};

use dualpose_data::cache::read_manifest;
use dualpose_data::check::{
    FramePolicy, OnError, ProblemKind, SkipLimit, SplitCheck, SplitReport, check_split,
};
use dualpose_data::nocs::read_image_list;
use dualpose_data::png_io::write_png_u8;
use dualpose_data::prepare::{PoseSource, PrepareJob, Prepared, prepare};

mod common;

use common::TempDir;

fn job(root: &Path, policy: FramePolicy) -> PrepareJob {
    PrepareJob {
        policy,
        shard_records: 64,
        ..common::job(root, PoseSource::Coord, 2)
    }
}

fn check(job: &PrepareJob) -> SplitReport {
    check_split(&SplitCheck::of_job("train", job), 2, &|_, _| {}).unwrap()
}

fn skip(max_skipped: SkipLimit) -> FramePolicy {
    FramePolicy {
        on_error: OnError::Skip,
        max_skipped,
    }
}

/// A defect planted in one frame: its kind and the file the check must name.
struct Planted {
    kind: ProblemKind,
    frame: String,
    path: PathBuf,
}

/// Plants one defect of each kind in frames 1 to 6 of the list (and a listed frame that does not
/// exist), in the order of [`ProblemKind::ALL`].
fn plant(root: &Path) -> Vec<Planted> {
    let list = root.join("CAMERA/train_list.txt");
    let images = read_image_list(&list).unwrap();
    let file = |i: usize, suffix: &str| root.join("CAMERA").join(format!("{}{suffix}", images[i]));
    let planted = |kind, i: usize, path: PathBuf| Planted {
        kind,
        frame: images[i].clone(),
        path,
    };
    let mut out = Vec::new();
    // A listed frame none of whose files exist.
    let absent = "train/99999/0000".to_string();
    let text = std::fs::read_to_string(&list).unwrap();
    std::fs::write(&list, format!("{text}{absent}\n")).unwrap();
    out.push(Planted {
        kind: ProblemKind::MissingEntry,
        frame: absent.clone(),
        path: root.join("CAMERA").join(&absent),
    });
    std::fs::remove_file(file(1, "_coord.png")).unwrap();
    out.push(planted(ProblemKind::MissingFile, 1, file(1, "_coord.png")));
    std::fs::write(file(2, "_color.png"), b"not a PNG at all").unwrap();
    out.push(planted(ProblemKind::Unreadable, 2, file(2, "_color.png")));
    let depth = std::fs::read(file(3, "_depth.png")).unwrap();
    std::fs::write(file(3, "_depth.png"), &depth[..depth.len() / 2]).unwrap();
    out.push(planted(ProblemKind::Truncated, 3, file(3, "_depth.png")));
    write_png_u8(&file(4, "_mask.png"), 20, 10, 1, &[255; 200]).unwrap();
    out.push(planted(ProblemKind::SizeMismatch, 4, file(4, "_mask.png")));
    std::fs::write(file(5, "_meta.txt"), "1 9 x y\n").unwrap();
    out.push(planted(ProblemKind::MalformedMeta, 5, file(5, "_meta.txt")));
    // Frame 6 names a model that obj_models lacks (in its first line of a real class).
    let meta = std::fs::read_to_string(file(6, "_meta.txt")).unwrap();
    let mut lines: Vec<String> = meta.lines().map(str::to_string).collect();
    let line = lines
        .iter()
        .position(|l| l.split_whitespace().nth(1).is_some_and(|c| c != "0"))
        .unwrap();
    let fields: Vec<String> = lines[line].split_whitespace().map(str::to_string).collect();
    let (id, class, synset) = (&fields[0], &fields[1], &fields[2]);
    lines[line] = format!("{id} {class} {synset} no-such-model");
    std::fs::write(file(6, "_meta.txt"), lines.join("\n") + "\n").unwrap();
    let model = root.join(format!("obj_models/train/{synset}/no-such-model/bbox.txt"));
    out.push(planted(ProblemKind::MissingModel, 6, model));
    out
}

#[test]
fn planted_defects_are_found_counted_and_skipped() {
    let dir = TempDir::new("check");
    let root = common::dataset(&dir, 24, 11, 2);

    // The generated set is clean: every file of every frame opened.
    let stop = FramePolicy::default();
    let clean = check(&job(&root, stop));
    assert!(clean.is_clean(), "{clean}");
    assert!(clean.frames >= 10, "{} frames", clean.frames);
    assert_eq!(clean.files, 5 * clean.frames);

    // Exactly the planted problems, one of each kind, naming their frames and files.
    let planted = plant(&root);
    let report = check(&job(&root, stop));
    assert_eq!(report.bad_frames, planted.len(), "{report}");
    assert_eq!(report.problems.len(), ProblemKind::ALL.len(), "{report}");
    for (kind, expected) in report.problems.iter().zip(&planted) {
        assert_eq!((kind.kind, kind.count), (expected.kind, 1), "{report}");
        assert_eq!(kind.first[0].frame, expected.frame, "{report}");
        assert_eq!(kind.first[0].path, expected.path, "{report}");
    }
    let text = report.to_string();
    assert!(text.contains("truncated: 1") && text.contains("7 frames with problems"));

    // `stop`: the first frame that cannot be read (frame 2; frame 1 is incomplete, which the
    // official rule skips) stops preparation, naming its file, and leaves no manifest.
    let cache = dir.0.join("cache");
    let err = prepare(&job(&root, stop), &cache, &|_, _| {}).unwrap_err();
    assert_eq!(err.path(), planted[2].path, "{err}");
    assert!(read_manifest(&cache).unwrap().is_none());

    // `skip`: the four unreadable frames are left out and listed by kind, the two incomplete
    // ones listed as the official rule leaves them out, the missing model counted.
    let built = prepare(&job(&root, skip(SkipLimit::Count(4))), &cache, &|_, _| {}).unwrap();
    let manifest = built.manifest();
    let kinds = |problems: &[dualpose_data::check::Problem]| -> Vec<(ProblemKind, PathBuf)> {
        problems.iter().map(|p| (p.kind, p.path.clone())).collect()
    };
    let expect = |range: std::ops::Range<usize>| -> Vec<(ProblemKind, PathBuf)> {
        planted[range]
            .iter()
            .map(|p| (p.kind, p.path.clone()))
            .collect()
    };
    assert_eq!(kinds(&manifest.unreadable), expect(2..6));
    let mut incomplete = kinds(&manifest.incomplete);
    incomplete.sort();
    assert_eq!(incomplete, expect(0..2));
    assert_eq!(manifest.skipped.missing_model, 1);
    assert_eq!(manifest.skipped.incomplete_images, 2);
    assert!(!manifest.is_empty());

    // The same cache is up to date under `skip`, and rebuilt (so failing) under `stop`.
    let again = prepare(&job(&root, skip(SkipLimit::Count(4))), &cache, &|_, _| {}).unwrap();
    assert!(matches!(again, Prepared::UpToDate(_)));
    assert!(prepare(&job(&root, stop), &cache, &|_, _| {}).is_err());

    // More unreadable frames than the limit (a count, or the default 1 % of the frames) is an
    // error listing them.
    for limit in [SkipLimit::Count(3), SkipLimit::default()] {
        let err = prepare(&job(&root, skip(limit)), &dir.0.join("c2"), &|_, _| {})
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("frames could not be read") && err.contains("_color.png"),
            "{err}"
        );
    }
    let half = prepare(
        &job(&root, skip(SkipLimit::Fraction(0.5))),
        &dir.0.join("c3"),
        &|_, _| {},
    );
    assert!(half.is_ok());
}
