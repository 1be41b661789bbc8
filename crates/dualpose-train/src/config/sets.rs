//! `--set key=value` overrides and the check of the dataset sections' tables.

use super::*;

/// Applies `key=value` (dotted path; the value parsed as TOML, or taken as a string) to `table`.
pub fn apply_set(table: &mut toml::Table, assignment: &str) -> Result<()> {
    let Some((key, raw)) = assignment.split_once('=') else {
        fail!(Config["--set"]; "--set `{assignment}`: expected key=value");
    };
    let key = key.trim();
    let path: Vec<&str> = key.split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        fail!(Config["--set"]; "--set `{assignment}`: empty key segment");
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let mut node = table;
    for (depth, segment) in path.iter().enumerate() {
        if depth == path.len() - 1 {
            node.insert((*segment).to_string(), value);
            return Ok(());
        }
        let entry = node
            .entry((*segment).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            toml::Value::Array(_) => {
                fail!(Config[key]; "--set `{key}`: `{segment}` is a list; set it whole, e.g. {segment}=[...]")
            }
            _ => fail!(Config[key]; "--set `{key}`: `{segment}` is not a table"),
        };
    }
    Ok(())
}

/// Gives every dataset section without a `kind` the default `nocs`, then checks each one alone
/// so that an error names its key (`data.train[1]`, `data.test`).
pub(super) fn check_dataset_sections(table: &mut toml::Table) -> Result<()> {
    let Some(toml::Value::Table(data)) = table.get_mut("data") else {
        return Ok(());
    };
    let with_kind = |value: &mut toml::Value| {
        if let toml::Value::Table(t) = value {
            t.entry("kind")
                .or_insert_with(|| toml::Value::String("nocs".into()));
        }
    };
    if let Some(toml::Value::Array(train)) = data.get_mut("train") {
        for (k, source) in train.iter_mut().enumerate() {
            with_kind(source);
            source.clone().try_into::<SourceSection>().map_err(|e| {
                TrainError::config(
                    format!("data.train[{k}]"),
                    format!("data.train[{k}]: {}", e.message()),
                )
            })?;
        }
    }
    if let Some(val) = data.get_mut("val") {
        with_kind(val);
        val.clone()
            .try_into::<SourceSection>()
            .map_err(|e| TrainError::config("data.val", format!("data.val: {}", e.message())))?;
    }
    if let Some(test) = data.get_mut("test") {
        with_kind(test);
        test.clone()
            .try_into::<TestSection>()
            .map_err(|e| TrainError::config("data.test", format!("data.test: {}", e.message())))?;
    }
    Ok(())
}
