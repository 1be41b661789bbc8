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
    // A changed setting rebuilds; an unknown key is refused, naming it.
    let (ok, stdout, _) = run(&["--set", "data.min_points=100"]);
    assert!(ok && !stdout.contains("train-0: up to date"), "{stdout}");
    let (ok, _, stderr) = run(&["--set", "data.minpoints=100"]);
    assert!(
        !ok && stderr.contains("minpoints") && stderr.contains("c.toml"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
