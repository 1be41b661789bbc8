//! The results-pickle reader never panics: on arbitrary bytes (property tests), on a real
//! results file with flipped bytes, and on every truncation of one, it returns frames or an
//! error naming the file.

use std::path::Path;

use dualpose_eval::results::read_results_file;
use proptest::prelude::*;

fn real_file() -> Vec<u8> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/results/results_0000.pkl");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Reads `bytes` as a results file: no panic, and an error names the file.
fn check(dir: &Path, bytes: &[u8]) -> Result<(), String> {
    let path = dir.join("results_x.pkl");
    std::fs::write(&path, bytes).map_err(|e| e.to_string())?;
    match read_results_file(&path) {
        Ok(_) => Ok(()),
        Err(e) if e.to_string().contains(&path.display().to_string()) => Ok(()),
        Err(e) => Err(format!("the error does not name the file: {e}")),
    }
}

#[test]
fn every_truncation_of_a_results_file_is_refused_naming_it() {
    let dir = tempfile::tempdir().expect("temporary folder");
    let bytes = real_file();
    for cut in 0..bytes.len() {
        if let Err(message) = check(dir.path(), &bytes[..cut]) {
            panic!("cut at {cut} of {}: {message}", bytes.len());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_are_refused_naming_the_file(
        bytes in proptest::collection::vec(any::<u8>(), 0..2000),
    ) {
        let dir = tempfile::tempdir().expect("temporary folder");
        let checked = check(dir.path(), &bytes);
        prop_assert!(checked.is_ok(), "{:?}", checked);
    }

    #[test]
    fn a_results_file_with_flipped_bytes_is_read_or_refused_naming_it(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 1..8),
    ) {
        let dir = tempfile::tempdir().expect("temporary folder");
        let mut bytes = real_file();
        for (at, mask) in flips {
            let i = at.index(bytes.len());
            bytes[i] ^= mask;
        }
        let checked = check(dir.path(), &bytes);
        prop_assert!(checked.is_ok(), "{:?}", checked);
    }
}
