//! `prepare` on generated datasets: records, targets, determinism, the atomicity of the cache.

use std::path::PathBuf;

use dualpose_data::cache::{Cache, read_manifest};
use dualpose_data::prepare::{PoseSource, PrepareJob, Prepared, prepare};

mod common;

use common::{TempDir, job};

fn dataset(dir: &TempDir) -> PathBuf {
    common::dataset(dir, 6, 3, 3)
}

#[test]
fn prepare_builds_a_complete_deterministic_cache_and_redoes_an_interrupted_one() {
    let dir = TempDir::new("cache");
    let root = dataset(&dir);
    let out_a = dir.0.join("cache-a");
    let coord = job(&root, PoseSource::Coord, 2);
    let built = prepare(&coord, &out_a, &|_, _| {}).unwrap();
    let Prepared::Built(manifest) = built else {
        panic!("expected a build")
    };
    assert!(manifest.len() >= 6, "{} records", manifest.len());
    assert!(manifest.shards.len() >= 2, "records are sharded by 4");
    assert_eq!(manifest.classes.iter().sum::<usize>(), manifest.len());
    assert_eq!(manifest.images.len(), 3);

    let cache = Cache::open(&out_a).unwrap();
    assert_eq!(cache.len(), manifest.len());
    for (i, r) in cache.records().enumerate() {
        let r = r.unwrap();
        assert!((1..=6).contains(&r.class_id));
        assert_eq!(r.observed.dis.len(), 256);
        assert_eq!(r.observed.points.len(), 128);
        let t = r.targets.expect("targets");
        let q = t.quaternion;
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4);
        // The size target is the metric extents: its norm is the box diagonal of a real object.
        let s = t.size.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((0.1..0.6).contains(&s), "size norm {s}");
        assert_eq!(cache.class_of(i).unwrap(), r.class_id);
    }
    assert!(
        cache
            .get(cache.len())
            .unwrap_err()
            .to_string()
            .contains("past the end")
    );
    cache.verify().unwrap();

    // Labels give the same targets as the coordinate-map alignment, to alignment accuracy.
    let out_l = dir.0.join("cache-l");
    prepare(&job(&root, PoseSource::Labels, 2), &out_l, &|_, _| {}).unwrap();
    let labelled = Cache::open(&out_l).unwrap();
    assert_eq!(labelled.len(), cache.len());
    for (a, b) in cache.records().zip(labelled.records()) {
        let (a, b) = (a.unwrap(), b.unwrap());
        let (ta, tb) = (a.targets.unwrap(), b.targets.unwrap());
        for k in 0..3 {
            assert!((ta.translation[k] - tb.translation[k]).abs() < 2e-3);
        }
        let dot: f32 = (0..4).map(|k| ta.quaternion[k] * tb.quaternion[k]).sum();
        assert!(dot.abs() > 0.9999, "quaternions differ: dot {dot}");
    }

    // Same job: up to date, nothing rewritten. One thread: identical bytes.
    assert!(matches!(
        prepare(&coord, &out_a, &|_, _| {}).unwrap(),
        Prepared::UpToDate(_)
    ));
    let out_b = dir.0.join("cache-b");
    prepare(&job(&root, PoseSource::Coord, 1), &out_b, &|_, _| {}).unwrap();
    for shard in &manifest.shards {
        assert_eq!(
            std::fs::read(out_a.join(&shard.file)).unwrap(),
            std::fs::read(out_b.join(&shard.file)).unwrap(),
            "{} differs between 1 and 2 threads",
            shard.file
        );
    }

    // An interrupted run (no manifest) is detected and redone; a damaged shard is an error.
    std::fs::remove_file(out_a.join("manifest.json")).unwrap();
    std::fs::write(out_a.join("shard-00009.bin.tmp"), b"partial").unwrap();
    assert!(read_manifest(&out_a).unwrap().is_none());
    let err = Cache::open(&out_a).unwrap_err().to_string();
    assert!(err.contains("interrupted"), "{err}");
    assert!(matches!(
        prepare(&coord, &out_a, &|_, _| {}).unwrap(),
        Prepared::Built(_)
    ));
    assert!(!out_a.join("shard-00009.bin.tmp").exists());
    assert_eq!(Cache::open(&out_a).unwrap().len(), cache.len());
    let shard = out_a.join(&manifest.shards[0].file);
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() - 10]).unwrap();
    let err = Cache::open(&out_a).unwrap_err().to_string();
    assert!(
        err.contains("shard-00000.bin") && err.contains("bytes"),
        "{err}"
    );
    // One flipped byte inside a shard's records opens (the sizes agree) but is caught the first
    // time the shard is read, and by a whole-cache verification, naming the shard.
    assert!(matches!(
        prepare(&coord, &out_a, &|_, _| {}).unwrap(),
        Prepared::Built(_)
    ));
    let mut bytes = std::fs::read(&shard).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x10;
    std::fs::write(&shard, &bytes).unwrap();
    let damaged = Cache::open(&out_a).unwrap();
    let err = damaged.get(0).unwrap_err().to_string();
    assert!(
        err.contains("shard-00000.bin") && err.contains("corrupted"),
        "{err}"
    );
    assert!(
        damaged
            .verify()
            .unwrap_err()
            .to_string()
            .contains("shard-00000.bin")
    );
    // Records of an intact shard still read.
    assert!(damaged.get(damaged.len() - 1).is_ok());
    // A changed setting rebuilds.
    let mut other = coord.clone();
    other.seed = 6;
    assert!(matches!(
        prepare(&other, &out_a, &|_, _| {}).unwrap(),
        Prepared::Built(_)
    ));
}

#[test]
fn broken_frames_are_errors_naming_the_file() {
    let dir = TempDir::new("broken");
    let root = dataset(&dir);
    let coord = job(&root, PoseSource::Coord, 1);
    let meta = root
        .join("CAMERA")
        .join(format!("{}_meta.txt", coord.images[1]));
    std::fs::write(&meta, "1 9 x y\n").unwrap();
    let err = prepare(&coord, &dir.0.join("cache"), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("_meta.txt") && err.contains("class id `9`"),
        "{err}"
    );
    assert!(read_manifest(&dir.0.join("cache")).unwrap().is_none());
    // A missing file makes the image incomplete: skipped and counted, not an error.
    std::fs::remove_file(&meta).unwrap();
    let built = prepare(&coord, &dir.0.join("cache"), &|_, _| {}).unwrap();
    assert_eq!(built.manifest().skipped.incomplete_images, 1);
}

#[test]
fn caches_concatenate_into_resumable_batches() {
    use dualpose_data::loader::{
        Augment, EpochSampler, Loader, SamplerState, TrainingSet, fetch, gather, stack,
    };
    use rand::SeedableRng;
    use std::sync::Arc;

    let dir = TempDir::new("loader");
    let root = dataset(&dir);
    let (a, b) = (dir.0.join("a"), dir.0.join("b"));
    prepare(&job(&root, PoseSource::Coord, 2), &a, &|_, _| {}).unwrap();
    prepare(&job(&root, PoseSource::Labels, 2), &b, &|_, _| {}).unwrap();
    let set = Arc::new(TrainingSet::open(&[a.clone(), b.clone()]).unwrap());
    let single = Cache::open(&a).unwrap().len();
    assert_eq!(set.len(), 2 * single);
    assert_eq!(
        set.get(single).unwrap(),
        Cache::open(&b).unwrap().get(0).unwrap()
    );

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let plain = gather(&set, &[0, single], &Augment::default(), &mut rng).unwrap();
    assert_eq!(plain.dis.len(), 2 * 16 * 16);
    assert_eq!(plain.rgb.len(), 2 * 16 * 16 * 3);
    assert_eq!(plain.points.len(), 2 * 128 * 3);
    assert_eq!(plain.quaternion.len(), 8);
    let jitter = Augment {
        point_jitter: 0.002,
        colour_jitter: 0.1,
        ..Augment::default()
    };
    let noisy = gather(&set, &[0, single], &jitter, &mut rng).unwrap();
    assert_ne!(noisy.points, plain.points);
    assert_ne!(noisy.rgb, plain.rgb);
    assert_eq!(
        noisy.quaternion, plain.quaternion,
        "targets are not augmented"
    );
    let gap = noisy
        .points
        .iter()
        .zip(&plain.points)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(gap < 0.02, "jitter of 2 mm moved a point by {gap} m");

    // DenseFusion's colour jitter changes the occupied colour cells only, and keeps each colour
    // a colour (in [0, 1] before the normalisation).
    let adjust = Augment {
        colour_adjust: true,
        ..Augment::default()
    };
    let adjusted = gather(&set, &[0, single], &adjust, &mut rng).unwrap();
    assert_eq!(adjusted.points, plain.points, "the geometry is left alone");
    assert_eq!(adjusted.dis, plain.dis);
    assert_ne!(adjusted.rgb, plain.rgb);
    let mean = dualpose_data::instance::RGB_MEAN;
    for (cell, d) in plain.dis.iter().enumerate() {
        let (a, p) = (
            &adjusted.rgb[3 * cell..3 * cell + 3],
            &plain.rgb[3 * cell..3 * cell + 3],
        );
        if *d > 0.0 {
            for k in 0..3 {
                let unit = a[k] + mean[k] / 255.0;
                assert!((-1e-5..=1.0 + 1e-5).contains(&unit), "{unit}");
            }
        } else {
            assert_eq!(a, p, "an empty cell stays empty");
        }
    }

    // The loader thread delivers what the sampler and gather give, and a loader restarted from
    // a saved state continues identically.
    let start = SamplerState {
        seed: 1,
        epoch: 0,
        position: 0,
    };
    let start_loader = |state: SamplerState| {
        let set = set.clone();
        Loader::start(
            move |i| fetch(&set, i),
            |records, indices, _| stack(&records, indices),
            EpochSampler::new(2 * single, 4, state).unwrap(),
            jitter,
            2,
        )
    };
    let loader = start_loader(start);
    let batches: Vec<_> = (0..5).map(|_| loader.next_batch().unwrap()).collect();
    drop(loader);
    let resume_state = batches[1].1;
    let resumed = start_loader(resume_state);
    // What the loader delivers is what gather gives for the sampler's indices.
    let first = batches[0].0.as_ref().unwrap();
    let mut sampler = EpochSampler::new(2 * single, 4, start).unwrap();
    let indices = sampler.next_batch();
    assert_eq!(first.indices, indices);
    assert_eq!(first.dis.len(), 4 * 16 * 16);
    for expected in &batches[2..] {
        let (batch, state) = resumed.next_batch().unwrap();
        assert_eq!(batch.unwrap(), *expected.0.as_ref().unwrap());
        assert_eq!(state, expected.1);
    }
    assert!(TrainingSet::open(&[dir.0.join("missing")]).is_err());
}

#[test]
fn camera_extents_are_used_as_in_bbox_txt_and_a_non_unit_diagonal_is_noted() {
    let dir = TempDir::new("extents");
    let root = dataset(&dir);
    let coord = job(&root, PoseSource::Coord, 1);
    let first = prepare(&coord, &dir.0.join("a"), &|_, _| {}).unwrap();
    assert!(
        first.manifest().warnings.is_empty(),
        "generated boxes have unit diagonals"
    );
    // Double every training model's box: the size targets double (no renormalisation) and each
    // model used is named in the warnings.
    let models = root.join("obj_models").join("train");
    let mut edited = 0;
    for synset in std::fs::read_dir(&models).unwrap().flatten() {
        for model in std::fs::read_dir(synset.path()).unwrap().flatten() {
            let path = model.path().join("bbox.txt");
            let text = std::fs::read_to_string(&path).unwrap();
            let doubled: Vec<String> = text
                .split_whitespace()
                .map(|v| format!("{:.6}", 2.0 * v.parse::<f64>().unwrap()))
                .collect();
            let rows = format!("{}\n{}\n", doubled[..3].join(" "), doubled[3..].join(" "));
            std::fs::write(&path, rows).unwrap();
            edited += 1;
        }
    }
    assert!(edited > 0);
    let second = prepare(&coord, &dir.0.join("b"), &|_, _| {}).unwrap();
    let warnings = &second.manifest().warnings;
    assert!(
        !warnings.is_empty() && warnings.len() <= edited,
        "{warnings:?}"
    );
    for w in warnings {
        let diagonal = w
            .split_once("bbox.txt: box diagonal ")
            .and_then(|(_, rest)| rest.split(',').next())
            .and_then(|d| d.parse::<f64>().ok());
        assert!(diagonal.is_some_and(|d| (d - 2.0).abs() < 1e-4), "{w}");
    }
    let (a, b) = (
        Cache::open(&dir.0.join("a")).unwrap(),
        Cache::open(&dir.0.join("b")).unwrap(),
    );
    assert_eq!(a.len(), b.len());
    for (k, (ra, rb)) in a.records().zip(b.records()).enumerate() {
        let sa = ra.unwrap().targets.unwrap().size;
        let sb = rb.unwrap().targets.unwrap().size;
        for i in 0..3 {
            assert!(
                (sb[i] - 2.0 * sa[i]).abs() <= 1e-5 * sa[i].abs().max(1.0),
                "record {k}"
            );
        }
    }
}

#[test]
fn the_compact_form_keeps_colours_exact_and_the_rest_to_half_precision() {
    use dualpose_data::cache::RecordForm;
    let dir = TempDir::new("compact");
    let root = dataset(&dir);
    let exact_job = job(&root, PoseSource::Coord, 2);
    let compact_job = PrepareJob {
        form: RecordForm::Compact,
        ..exact_job.clone()
    };
    // The exact form stays out of the fingerprint (caches made before the compact form are up
    // to date); the compact form is in it.
    assert!(!serde_json::to_string(&exact_job).unwrap().contains("form"));
    assert_ne!(exact_job.fingerprint(), compact_job.fingerprint());
    let (a, b) = (dir.0.join("exact"), dir.0.join("compact"));
    prepare(&exact_job, &a, &|_, _| {}).unwrap();
    prepare(&compact_job, &b, &|_, _| {}).unwrap();
    let (exact, compact) = (Cache::open(&a).unwrap(), Cache::open(&b).unwrap());
    assert_eq!(compact.manifest().record_form, RecordForm::Compact);
    assert_eq!(exact.len(), compact.len());
    // 16 x 16 maps and 128 points: 80 + 4 (256 + 3 * 256 + 3 * 128) bytes against
    // 80 + 2 * 256 + 3 * 256 + 2 * 3 * 128.
    assert_eq!(
        exact.manifest().record_bytes,
        80 + 4 * (4 * 256 + 384) + 384
    );
    assert_eq!(compact.manifest().record_bytes, 80 + 512 + 768 + 768 + 384);
    let mut farthest = 0;
    for (x, c) in exact.records().zip(compact.records()) {
        let (x, c) = (x.unwrap(), c.unwrap());
        assert_eq!(x.targets, c.targets);
        assert_eq!(x.observed.centroid, c.observed.centroid);
        assert_eq!(x.observed.rgb, c.observed.rgb, "colours are exact");
        assert_eq!(
            x.observed.colours, c.observed.colours,
            "so are the points' colours"
        );
        assert_eq!(x.observed.colours.len(), x.observed.points.len());
        // A point that is its cell's farthest has the cell's colour: each colour is its point's.
        let n = exact.manifest().grid;
        for (p, colour) in x.observed.points.iter().zip(&x.observed.colours) {
            let (a, b, r) = dualpose_geometry::spherical::cell_of(*p, n);
            let cell = a * n + b;
            if x.observed.dis[cell] == r {
                assert_eq!(&x.observed.rgb[3 * cell..3 * cell + 3], colour);
                farthest += 1;
            }
        }
        for (d, e) in x.observed.dis.iter().zip(&c.observed.dis) {
            assert!((d - e).abs() <= d.abs() / 2048.0, "{d} vs {e}");
            assert_eq!(*d == 0.0, *e == 0.0);
        }
        for (p, q) in x.observed.points.iter().zip(&c.observed.points) {
            for k in 0..3 {
                assert!(
                    (p[k] - q[k]).abs() <= p[k].abs() / 2048.0 + 1e-7,
                    "{p:?} vs {q:?}"
                );
            }
        }
    }
    assert!(farthest > 0, "no point was its cell's farthest");
    // A shard whose header names another form than the manifest is refused.
    let manifest = b.join("manifest.json");
    let text = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(
        &manifest,
        text.replace("\"record_form\": \"compact\"", "\"record_form\": \"exact\""),
    )
    .unwrap();
    assert!(Cache::open(&b).is_err());
}
