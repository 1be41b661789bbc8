use super::*;

const BASE: &str = r#"
[data]
batch_size = 8
cache_dir = "c"

[[data.train]]
root = "data/synth"
style = "camera"
list = "train_list.txt"

[model]
preset = "small"
n_points = 32

[optim]
max_steps = 20
"#;

/// The message of a configuration that must be refused, checking that it is a
/// [`TrainError::Config`].
fn err(text: &str, sets: &[&str]) -> String {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    match Config::parse(text, &sets) {
        Ok(_) => panic!("accepted {sets:?}"),
        Err(e) => {
            assert!(matches!(e.root(), TrainError::Config { .. }), "{e:?}");
            e.to_string()
        }
    }
}

#[test]
fn parses_defaults_presets_and_overrides() {
    let c = Config::parse(BASE, &["optim.lr=0.001".into(), "data.batch_size=4".into()]).unwrap();
    assert_eq!(c.data.batch_size, 4);
    assert_eq!(c.optim.lr, 0.001);
    assert_eq!(c.optim.lr_decay_steps, 50_000);
    let SourceSection::Nocs(source) = &c.data.train[0] else {
        panic!("a source without kind is nocs");
    };
    assert_eq!(source.pose_source, PoseSource::Coord);
    let m = c.model_config().unwrap();
    assert_eq!((m.grid, m.n_points), (32, 32));
    let paper = Config::parse("", &[]).unwrap().model_config().unwrap();
    assert_eq!(paper, DualPoseNetConfig::paper());
    let c = Config::parse(BASE, &["model.variant=no_implicit".into()]).unwrap();
    assert!(!c.model_config().unwrap().implicit);
    // --set of a new string value and of a nested new table.
    let c = Config::parse(BASE, &["eval.iou_mode=fixed".into()]).unwrap();
    assert_eq!(c.eval.iou_mode, IouMode::Fixed);
    let c = Config::parse(BASE, &["optim.loss=l2".into()]).unwrap();
    assert_eq!(c.optim.loss, LossKind::L2);
    assert_eq!(c.optim.training_loss(), Loss::l2());
    // Huber's delta: the official 1 unless set.
    assert_eq!(
        Config::parse(BASE, &[]).unwrap().optim.training_loss(),
        Loss::OFFICIAL
    );
    let small = Config::parse(BASE, &["optim.huber_delta=0.01".into()]).unwrap();
    assert_eq!(small.optim.training_loss(), Loss::huber(0.01));
    // Adam's form: TensorFlow's (the official code) unless set, for training and refinement.
    assert_eq!(c.optim.adam_form, AdamForm::TensorFlow);
    assert_eq!(c.refine_config(Loss::l2()).adam_form, AdamForm::TensorFlow);
    let torch = Config::parse(
        BASE,
        &[
            "optim.adam_form=pytorch".into(),
            "refine.adam_form=pytorch".into(),
        ],
    )
    .unwrap();
    assert_eq!(torch.optim.adam_form, AdamForm::PyTorch);
    assert_eq!(
        torch.refine_config(Loss::OFFICIAL).adam_form,
        AdamForm::PyTorch
    );
    assert!(err(BASE, &["optim.adam_form=torch"]).contains("adam_form"));
    // The resolved TOML parses back to the same configuration.
    let resolved = c.resolved_toml().unwrap();
    let again = Config::parse(&resolved, &[]).unwrap();
    assert_eq!(again.model_config().unwrap(), c.model_config().unwrap());
    assert_eq!(again.optim, c.optim);
    assert_eq!(again.data, c.data);
}

#[test]
fn the_shipped_configs_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let c = Config::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!c.data.train.is_empty(), "{}", path.display());
            seen += 1;
        }
    }
    assert_eq!(seen, 10);
    // VI-Net's paper configurations: the official network, points, schedule and Adam.
    for (name, sources) in [("vinet_camera25.toml", 1), ("vinet_real275.toml", 2)] {
        let c = Config::load(&dir.join(name), &[]).unwrap();
        assert_eq!(
            c.model,
            ModelConfig::VINet(dualpose_model::VINetConfig::paper()),
            "{name}"
        );
        assert_eq!(c.data.train.len(), sources, "{name}");
        // REAL275's epochs draw the official 75 % CAMERA, 25 % REAL.
        let shares: &[f64] = if sources == 2 { &[0.75, 0.25] } else { &[] };
        assert_eq!(c.data.shares, shares, "{name}");
        assert_eq!(
            c.vinet.ts.network,
            dualpose_model::vinet::pointnet::TsNetConfig::paper()
        );
        assert_eq!(c.cache_shape(), (64, 2048), "{name}");
        let s = crate::schedule::Schedule::of(&c.optim);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * 2000.0 / 200_000.0).cos());
        assert!(
            (s.at(0) - 1e-6).abs() < 1e-15,
            "{name}: the warm-up's start"
        );
        assert!(
            (s.at(2000) - 1e-3 * cosine).abs() < 1e-15,
            "{name}: its end"
        );
        assert_eq!((s.at(200_000), c.optim.max_steps), (0.0, 200_000), "{name}");
        assert_eq!(
            (c.optim.betas, c.optim.eps, c.data.batch_size),
            ([0.5, 0.999], 1e-6, 128),
            "{name}"
        );
    }
    let embedded = Config::load(&dir.join("synthetic-vinet.toml"), &[]).unwrap();
    assert_eq!(
        embedded.model,
        ModelConfig::VINet(dualpose_model::VINetConfig::small())
    );
    assert!(embedded.data.synthesize.is_some());
    let real = Config::load(&dir.join("real275.toml"), &[]).unwrap();
    assert_eq!(real.data.train.len(), 2, "CAMERA + REAL");
    assert_eq!(real.model_config().unwrap(), DualPoseNetConfig::paper());
    let ycb = Config::load(&dir.join("ycb_video.toml"), &[]).unwrap();
    assert!(matches!(ycb.data.train[0], SourceSection::Ycb(_)));
    assert!(matches!(ycb.data.test, Some(TestSection::Ycb(_))));
    let linemod = Config::load(&dir.join("linemod.toml"), &[]).unwrap();
    assert!(matches!(linemod.data.test, Some(TestSection::Linemod(_))));
    for (name, c) in [("ycb_video.toml", &ycb), ("linemod.toml", &linemod)] {
        assert!(
            c.iterative.enabled,
            "{name}: the paper's DualPoseNet (Iterative)"
        );
        assert_eq!(
            c.first_stage_steps(),
            300_000,
            "{name}: the full first stage"
        );
        assert!(
            c.optim.max_steps > 300_000,
            "{name}: a second stage after it"
        );
    }
    for name in ["synthetic-ycb.toml", "synthetic-linemod.toml"] {
        let c = Config::load(&dir.join(name), &[]).unwrap();
        assert!(c.iterative.enabled, "{name}");
        assert!(c.first_stage_steps() < c.optim.max_steps, "{name}");
        assert!(c.data.synthesize.is_some(), "{name}");
    }
}

#[test]
fn the_iterative_section_is_checked() {
    let base = "[data]\nroot = \"d\"\n[[data.train]]\nkind = \"ycb\"\nlist = \"l.txt\"\n\
                [optim]\nmax_steps = 100\n[iterative]\nenabled = true\n";
    let ok = Config::parse(base, &["iterative.start=60".into()]).unwrap();
    assert_eq!(ok.first_stage_steps(), 60);
    assert_eq!(
        ok.iterative_config().unwrap().feature_dim,
        ok.model_config().unwrap().feature_dim()
    );
    for (set, key) in [
        ("iterative.start=0", "iterative.start"),
        ("iterative.start=100", "iterative.start"),
        ("iterative.point_widths=[]", "point_widths"),
        ("iterative.test_iterations=0", "iterative.test_iterations"),
    ] {
        let sets = vec!["iterative.start=60".to_string(), set.to_string()];
        let err = Config::parse(base, &sets).unwrap_err().to_string();
        assert!(err.contains(key), "{set}: {err}");
    }
    let off = Config::parse(base, &["iterative.enabled=false".into()]).unwrap();
    assert_eq!(off.first_stage_steps(), 100);
    // At test time: the trained count unless test_iterations says otherwise, and the points
    // the refiner reads in training.
    let test = ok.iterative.test_overrides();
    assert_eq!((test.iterations, test.points), (Some(2), Some(256)));
    let four = Config::parse(
        base,
        &[
            "iterative.start=60".into(),
            "iterative.test_iterations=4".into(),
        ],
    )
    .unwrap();
    assert_eq!(four.iterative.test_overrides().iterations, Some(4));
}

#[test]
fn data_root_is_the_default_and_the_base_of_relative_roots() {
    let text = "[data]\nroot = \"/mnt/nocs\"\n\n[[data.train]]\nlist = \"a.txt\"\n\n\
                [[data.train]]\nroot = \"Real\"\nstyle = \"real\"\nlist = \"b.txt\"\n\n\
                [[data.train]]\nroot = \"/elsewhere\"\nlist = \"c.txt\"\n\n\
                [data.test]\ndetections = \"seg\"\n";
    let c = Config::parse(text, &[]).unwrap();
    let roots: Vec<&Path> = c.data.train.iter().map(|s| s.root()).collect();
    assert_eq!(
        roots,
        [
            Path::new("/mnt/nocs"),
            Path::new("/mnt/nocs/Real"),
            Path::new("/elsewhere")
        ]
    );
    let Some(TestSection::Nocs(test)) = &c.data.test else {
        panic!("a NOCS test split");
    };
    assert_eq!(test.root, Path::new("/mnt/nocs"));
    // `--set data.root` moves the whole config; the resolved config names every root in full
    // and parses back to the same roots.
    let moved = Config::parse(text, &["data.root=/disk2".into()]).unwrap();
    assert_eq!(moved.data.train[1].root(), Path::new("/disk2/Real"));
    let again = Config::parse(&moved.resolved_toml().unwrap(), &[]).unwrap();
    assert_eq!(again.data.train, moved.data.train);
    assert_eq!(again.data.root, None);
    // Without data.root every root is required, and the error names the source.
    assert!(
        err("[[data.train]]\nlist = \"a.txt\"\n", &[]).contains("data.train[0].root is missing")
    );
    assert!(err(text, &["data.root=\"\""]).contains("data.root is empty"));
}

#[test]
fn every_rejection_names_the_key() {
    let cases: &[(&[&str], &str)] = &[
        (&["data.batchsize=3"], "unknown field `batchsize`"),
        (&["data.batch_size=0"], "data.batch_size"),
        (&["optim.lr=-1"], "optim.lr"),
        (
            &["optim.huber_delta=0"],
            "optim.huber_delta = 0 must be a positive number",
        ),
        (&["optim.loss=cosine"], "unknown variant `cosine`"),
        (&["model.widths=3"], "unknown key model.widths"),
        (&["model.preset=big"], "model.preset"),
        (&["model.grid=30"], "[model]"),
        (&["nonsense"], "key=value"),
        (&["checkpoint.keep=0"], "checkpoint.keep"),
        (&["eval.iou_mode=strange"], "unknown IoU mode"),
    ];
    for (sets, needle) in cases {
        let message = err(BASE, sets);
        assert!(message.contains(needle), "{sets:?}: {message}");
    }
    assert!(err("[data]\nbatch_size = \"x\"", &[]).contains("batch_size"));
    let bad_style = err(
        "[[data.train]]\nroot = \"r\"\nstyle = \"fake\"\nlist = \"l\"",
        &[],
    );
    assert!(
        bad_style.contains("data.train[0]") && bad_style.contains("unknown style `fake`"),
        "{bad_style}"
    );
    assert!(err("[data", &[]).contains("invalid TOML"));
    assert!(err("[weird]\n", &[]).contains("unknown field `weird`"));
}

#[test]
fn each_dataset_kind_takes_exactly_its_own_keys() {
    // A key of another kind is refused, naming the section and the key.
    let nocs_test = "data.test={root = \"r\", detections = \"d\", posecnn = \"p\"}";
    let message = err(BASE, &[nocs_test]);
    assert!(
        message.contains("data.test") && message.contains("unknown field `posecnn`"),
        "{message}"
    );
    let ycb_test = "data.test={kind = \"ycb\", root = \"r\", list = \"k\", segnet = true}";
    assert!(err(BASE, &[ycb_test]).contains("unknown field `segnet`"));
    // Required keys of each kind.
    let message = err(BASE, &["data.test={root = \"r\"}"]);
    assert!(message.contains("missing field `detections`"), "{message}");
    let message = err(BASE, &["data.test={kind = \"ycb\", root = \"r\"}"]);
    assert!(message.contains("missing field `list`"), "{message}");
    let unknown = "data.train=[{root = \"r\", list = \"l\", kind = \"kitti\"}]";
    let message = err(BASE, &[unknown]);
    assert!(
        message.contains("data.train[0]") && message.contains("kitti"),
        "{message}"
    );
    let message = err(
        BASE,
        &["data.train=[{kind = \"linemod\", root = \"r\", list = \"val\"}]"],
    );
    assert!(message.contains("unknown variant `val`"), "{message}");
    let lm = Config::parse(
        BASE,
        &[
            "data.train=[{kind = \"linemod\", root = \"r\", list = \"train\", objects = [1, 2]}]"
                .into(),
        ],
    )
    .unwrap();
    let SourceSection::Linemod(source) = &lm.data.train[0] else {
        panic!("a LineMOD source");
    };
    assert_eq!(
        (source.list, source.objects.as_slice()),
        (LinemodSplit::Train, &[1, 2][..])
    );
}

#[test]
fn data_synthesize_takes_every_setting_of_dualpose_synth() {
    let text = format!(
        "{BASE}\n[data.synthesize]\nroot = \"gen\"\nstyle = \"real\"\nimages = 40\nseed = 4\nviews_per_scene = 5\ntrain_models = 3\ntest_models = 1\ntest_fraction = 0.3\nholdout_fraction = 0.0\ndepth_noise_mm = 3.0\ndepth_holes = 0.05\ndetection_noise = true\nthreads = 1\n"
    );
    let c = Config::parse(&text, &[]).unwrap();
    let s = c.data.synthesize.as_ref().expect("synthesize");
    let generated = dualpose_synth::SynthConfig::from_settings(s, 7);
    assert_eq!(generated.style.to_string(), "real");
    assert_eq!(
        (generated.images, generated.seed, generated.views_per_scene),
        (40, 4, 5)
    );
    assert_eq!((generated.train_models, generated.test_models), (3, 1));
    assert_eq!(
        (generated.test_fraction, generated.holdout_fraction),
        (0.3, 0.0)
    );
    assert_eq!(
        (generated.depth_noise_mm, generated.depth_holes),
        (3.0, 0.05)
    );
    assert!(generated.detection_noise);
    assert_eq!(generated.threads, 1, "threads given: not data.workers");
    // Left out, a setting takes the generator's default.
    let c = Config::parse(
        &format!("{BASE}\n[data.synthesize]\nroot = \"gen\"\nimages = 8\n"),
        &[],
    )
    .unwrap();
    let defaults = dualpose_synth::SynthConfig::new(dualpose_data::nocs::Style::Camera, 8, 0);
    assert_eq!(
        dualpose_synth::SynthConfig::from_settings(
            &c.data.synthesize.expect("synthesize"),
            defaults.threads
        ),
        defaults
    );
    let e = err(
        &format!("{BASE}\n[data.synthesize]\nroot = \"gen\"\nimages = 0\n"),
        &[],
    );
    assert!(e.contains("data.synthesize.images"), "{e}");
    let e = err(
        &format!("{BASE}\n[data.synthesize]\nimages = 8\nshadows = 1\n"),
        &[],
    );
    assert!(e.contains("shadows"), "{e}");
}

/// The key a refused configuration's error names, as its field.
fn refused_key(text: &str, sets: &[&str]) -> String {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    match Config::parse(text, &sets) {
        Ok(_) => panic!("accepted {sets:?}"),
        Err(e) => match e.root() {
            TrainError::Config { key, .. } => key.clone(),
            other => panic!("not a configuration error: {other:?}"),
        },
    }
}

#[test]
fn configuration_errors_carry_their_key() {
    let text = "[data]\nroot = \"d\"\n[[data.train]]\nstyle = \"camera\"\nlist = \"l\"\n";
    assert_eq!(refused_key(text, &["data.batch_size=0"]), "data.batch_size");
    assert_eq!(refused_key(text, &["optim.lr=-1"]), "optim.lr");
    assert_eq!(refused_key(text, &["model.kind=\"posenet\""]), "model.kind");
    assert_eq!(refused_key(text, &["log.every=0"]), "log.every");
    assert_eq!(refused_key(text, &["nonsense"]), "--set");
}

#[test]
fn the_instance_level_configs_give_the_object_and_jitter_the_colours() {
    // The object index as an input and DenseFusion's colour jitter (docs/evaluation.md,
    // "Instance level on four splits").
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    for name in [
        "ycb_video.toml",
        "linemod.toml",
        "synthetic-ycb.toml",
        "synthetic-linemod.toml",
    ] {
        let c = Config::load(&dir.join(name), &[]).unwrap();
        let model = c.model_config().unwrap();
        assert_eq!(
            model.object_input,
            dualpose_model::ObjectInput::Embedding,
            "{name}"
        );
        assert!(
            model.objects >= 16 && c.data.augment.colour_adjust,
            "{name}"
        );
    }
}

#[test]
fn the_object_input_takes_its_count_from_the_instance_level_dataset() {
    let ycb = "data.train=[{kind = \"ycb\", root = \"r\", list = \"image_sets/train.txt\"}]";
    let lm = "data.train=[{kind = \"linemod\", root = \"r\", list = \"train\", objects = [1, 2]}]";
    for (source, objects) in [(ycb, 22), (lm, 16)] {
        for input in ["heads", "embedding"] {
            let set = format!("model.object_input=\"{input}\"");
            let c = Config::parse(BASE, &[source.into(), set]).unwrap();
            let model = c.model_config().unwrap();
            assert_eq!(model.objects, objects, "{source} {input}");
            assert!(
                model
                    .init(&burn::tensor::Device::flex())
                    .unwrap()
                    .takes_objects()
            );
        }
    }
    // Too few rows for the dataset's labels, and a category-level dataset, are refused by key.
    let few = Config::parse(
        BASE,
        &[
            ycb.into(),
            "model.object_input=\"heads\"".into(),
            "model.objects=6".into(),
        ],
    )
    .unwrap();
    let key = |e: TrainError| match e.root() {
        TrainError::Config { key, .. } => key.clone(),
        other => panic!("{other:?}"),
    };
    assert_eq!(key(few.model_config().unwrap_err()), "model.objects");
    let nocs = Config::parse(BASE, &["model.object_input=\"heads\"".into()]).unwrap();
    assert_eq!(key(nocs.model_config().unwrap_err()), "model.object_input");
    // The default is no object input, as every saved network had.
    let plain = Config::parse(BASE, &[ycb.into()])
        .unwrap()
        .model_config()
        .unwrap();
    assert_eq!(plain.object_input, dualpose_model::ObjectInput::None);
    assert_eq!(plain.objects, 0);
}
