//! `dualpose prepare` end to end: a configuration that generates its data, then the caches.

use std::path::PathBuf;
use std::process::Command;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dualpose-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn prepare_generates_the_data_and_builds_up_to_date_caches() {
    let dir = temp("prepare");
    let config = dir.join("c.toml");
    // The shared tiny configuration of the training tests.
    let text = include_str!("../../../tests/fixtures/configs/tiny-real.toml")
        .replace("@DIR@", &dir.display().to_string());
    std::fs::write(&config, text).unwrap();
    let run = |extra: &[&str]| {
        let output = Command::new(env!("CARGO_BIN_EXE_dualpose"))
            .arg("prepare")
            .arg("--config")
            .arg(&config)
            .args(extra)
            .output()
            .unwrap();
        (
            output.status.success(),
            String::from_utf8_lossy(&output.stdout).into_owned(),
            String::from_utf8_lossy(&output.stderr).into_owned(),
        )
    };
    let (ok, stdout, stderr) = run(&[]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(dir.join("data/synth.json").is_file());
    assert!(
        stdout.contains("train-0:") && stdout.contains("instances from 28 images"),
        "{stdout}"
    );
    assert!(
        stdout.contains("val:") && stdout.contains("instances from 4 images"),
        "{stdout}"
    );
    assert!(
        std::fs::read_to_string(dir.join("cache/config.toml"))
            .unwrap()
            .contains("grid = 32")
    );
    let (ok, stdout, _) = run(&["--verify"]);
    assert!(
        ok && stdout.contains("up to date") && stdout.contains("every shard matches"),
        "{stdout}"
    );
    // A flipped byte in a shard is found by --verify, naming the shard.
    let shard = dir.join("cache/train-0/shard-00000.bin");
    let mut bytes = std::fs::read(&shard).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x04;
    std::fs::write(&shard, &bytes).unwrap();
    let (ok, _, stderr) = run(&["--verify"]);
    assert!(
        !ok && stderr.contains("shard-00000.bin") && stderr.contains("corrupted"),
        "{stderr}"
    );
    bytes[middle] ^= 0x04;
    std::fs::write(&shard, &bytes).unwrap();
    // A shard cut short is rebuilt, and the rebuild says which shard and why before it starts.
    std::fs::write(&shard, &bytes[..middle]).unwrap();
    let (ok, stdout, stderr) = run(&[]);
    let said = format!("{stdout}{stderr}");
    let notice = said.find("rebuilding the cache").expect("a notice");
    assert!(
        ok && said[notice..].contains("shard-00000.bin")
            && said[notice..].contains(&format!("{middle} bytes, expected")),
        "{said}"
    );
    assert!(
        notice < said.find("instances from 28 images").expect("rebuilt"),
        "{said}"
    );
    // A changed setting rebuilds, saying so; an unknown key is refused, naming it.
    let (ok, stdout, stderr) = run(&["--set", "data.min_points=100"]);
    assert!(ok && !stdout.contains("train-0: up to date"), "{stdout}");
    assert!(
        format!("{stdout}{stderr}")
            .contains("rebuilding the cache: it was prepared with other settings"),
        "{stdout}{stderr}"
    );
    let (ok, _, stderr) = run(&["--set", "data.minpoints=100"]);
    assert!(
        !ok && stderr.contains("minpoints") && stderr.contains("c.toml"),
        "{stderr}"
    );
    check_data_then_skip_and_count(&dir, &config, &run);
    let _ = std::fs::remove_dir_all(&dir);
}

/// What a run of the binary gave: success, stdout, stderr.
type Outcome = (bool, String, String);

/// Runs the binary with `args`.
fn dualpose(args: &[&str]) -> Outcome {
    let output = Command::new(env!("CARGO_BIN_EXE_dualpose"))
        .args(args)
        .output()
        .unwrap();
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// `check-data` on the generated set (clean), then with a truncated depth image and a meta line
/// naming a missing model: it reports both and fails; `prepare` stops on the depth file under
/// `stop` and leaves it out under `skip`.
fn check_data_then_skip_and_count(
    dir: &std::path::Path,
    config: &std::path::Path,
    prepare: &dyn Fn(&[&str]) -> Outcome,
) {
    let config = config.to_str().unwrap();
    let json = dir.join("check.json");
    let json_arg = json.to_str().unwrap();
    let (ok, stdout, stderr) = dualpose(&["check-data", "--config", config, "--json", json_arg]);
    assert!(ok, "{stdout}\n{stderr}");
    for split in ["train-0", "val", "test"] {
        assert!(stdout.contains(&format!("{split} (")), "{stdout}");
    }
    assert_eq!(stdout.matches("no problems").count(), 3, "{stdout}");

    let list = std::fs::read_to_string(dir.join("data/Real/train_list.txt")).unwrap();
    let frames: Vec<&str> = list.lines().collect();
    let frame = |i: usize, suffix: &str| dir.join(format!("data/Real/{}{suffix}", frames[i]));
    let depth = std::fs::read(frame(0, "_depth.png")).unwrap();
    std::fs::write(frame(0, "_depth.png"), &depth[..depth.len() - 100]).unwrap();
    // The first meta line of a real class names a model obj_models lacks.
    let meta = std::fs::read_to_string(frame(1, "_meta.txt")).unwrap();
    let mut renamed = false;
    let lines: Vec<String> = meta
        .lines()
        .map(|line| {
            let f: Vec<&str> = line.split_whitespace().collect();
            if !renamed && f.len() == 3 && f[1] != "0" {
                renamed = true;
                format!("{} {} no_such_model", f[0], f[1])
            } else {
                line.to_string()
            }
        })
        .collect();
    assert!(renamed, "{meta}");
    std::fs::write(frame(1, "_meta.txt"), lines.join("\n") + "\n").unwrap();

    let (ok, stdout, stderr) = dualpose(&["check-data", "--config", config, "--json", json_arg]);
    assert!(
        !ok && stderr.contains("1 of 3 splits have problems"),
        "{stderr}"
    );
    assert!(
        stdout.contains("truncated: 1") && stdout.contains("missing_model: 1"),
        "{stdout}"
    );
    let reports: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(reports[0]["bad_frames"], 2, "{reports}");
    assert_eq!(reports[0]["problems"][0]["kind"], "truncated");
    assert_eq!(reports[1]["problems"].as_array().map(Vec::len), Some(0));

    // `stop` (the default) names the file once and points to check-data; `skip` goes on.
    let (ok, _, stderr) = prepare(&["--set", "data.min_points=64"]);
    assert!(!ok && stderr.contains("_depth.png"), "{stderr}");
    assert!(
        stderr.contains("check-data") && !stderr.contains("Caused by"),
        "{stderr}"
    );
    assert_eq!(stderr.matches("_depth.png").count(), 1, "{stderr}");
    let (ok, stdout, stderr) =
        prepare(&["--set", "data.on_error=skip", "--set", "data.max_skipped=1"]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stdout.contains("1 frames left out that could not be read")
            && stdout.contains("truncated: 1"),
        "{stdout}"
    );
    let (ok, _, stderr) = prepare(&[
        "--set",
        "data.on_error=skip",
        "--set",
        "data.max_skipped=-1",
    ]);
    assert!(
        !ok && stderr.contains("max_skipped") && stderr.contains("-1"),
        "{stderr}"
    );
}
