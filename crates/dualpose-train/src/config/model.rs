//! `[model]` and `[vinet]`: the model registry's configuration types, and the resolution of
//! `[model]` (its preset, variant and overrides) into every field of the network.

use super::*;

/// The network a configuration trains: the model registry's configuration types by `[model]
/// kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind")]
pub enum ModelConfig {
    /// DualPoseNet (`kind = "dualposenet"`, the default).
    #[serde(rename = "dualposenet")]
    DualPoseNet(DualPoseNetConfig),
    /// VI-Net's rotation network (`kind = "vinet"`).
    #[serde(rename = "vinet")]
    VINet(VINetConfig),
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self::DualPoseNet(DualPoseNetConfig::paper())
    }
}

impl ModelConfig {
    /// The `kind` names, for messages.
    pub const KINDS: [&str; 2] = ["dualposenet", "vinet"];

    /// The kind's name as `[model] kind` spells it.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::DualPoseNet(_) => "dualposenet",
            Self::VINet(_) => "vinet",
        }
    }
}

/// `[vinet]`: how VI-Net trains (the official `config/base.yaml` and `provider/dataset.py`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VINetSection {
    /// Points per instance the caches keep, which the maps are built from (official
    /// `sample_num` 2048).
    pub points: usize,
    /// Weight of the two viewpoint classifiers' focal losses (official `vp_weight` 100).
    pub viewpoint_weight: f64,
    /// The training maps are centred by the ground-truth translation plus a uniform offset in
    /// `[-t, t]` per axis (metres; official 0.02).
    pub translation_noise: f64,
    /// ... and divided by the ground-truth diagonal over a uniform factor in this range
    /// (official 0.8 to 1.2).
    pub scale_noise: [f64; 2],
    /// Each training instance is turned about its own axes by three angles drawn uniformly in
    /// `[-d, d]` degrees (official 20; 0: off).
    pub rotation_degrees: f64,
    /// The official colour handling: torchvision's `ColorJitter(0.2, 0.2, 0.2, 0.05)` on every
    /// instance and, on CAMERA-style (synthetic) images, `rgb_add_noise`'s per-pixel parts.
    pub colour_augment: bool,
    /// The translation-and-size network (`[vinet.ts]`).
    pub ts: TsSection,
}

/// `[vinet.ts]`: VI-Net's translation-and-size network (PointNet++, the official `--mode ts`),
/// trained after the rotation network as its own stage in the run folder's `ts/`, on the same
/// points with the official augmentation (the random rotation, each object axis scaled by a
/// factor in `scale_noise`, the points centred by their mean and moved by `translation_noise`,
/// the colour handling). In the file: `enabled`, `steps`, a `preset` (`paper`, the default, or
/// `small`) and any field of [`TsNetConfig`] over it, resolved into `network` when read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TsSection {
    /// Whether the run trains it; without it VI-Net's rotation is evaluated on another model's
    /// translation and size (`dualpose eval --vinet`).
    pub enabled: bool,
    /// Its steps under `[optim]`'s schedule and Adam (0: `optim.max_steps`).
    pub steps: usize,
    /// Its network.
    pub network: TsNetConfig,
}

impl Default for TsSection {
    fn default() -> Self {
        Self {
            enabled: true,
            steps: 0,
            network: TsNetConfig::paper(),
        }
    }
}

impl Default for VINetSection {
    fn default() -> Self {
        Self {
            points: 2048,
            viewpoint_weight: dualpose_model::vinet::loss::VIEWPOINT_WEIGHT,
            translation_noise: 0.02,
            scale_noise: [0.8, 1.2],
            rotation_degrees: 20.0,
            colour_augment: true,
            ts: TsSection::default(),
        }
    }
}

/// Replaces the `[model]` table of a configuration by every field of the network it names (its
/// preset, variant and overrides resolved), so that `[model]` deserializes into
/// [`DualPoseNetConfig`]; an unknown key or invalid value is an error naming it.
pub(super) fn resolve_model_section(table: &mut toml::Table) -> Result<()> {
    let model = match table.get("model") {
        None => toml::Table::new(),
        Some(toml::Value::Table(model)) => model.clone(),
        Some(other) => fail!(Config["model"]; "[model] must be a table, not {other}"),
    };
    let resolved = resolve_model(&model)?;
    let as_table = toml::Table::try_from(&resolved)
        .map_err(|e| TrainError::config("model", format!("model section as TOML: {e}")))?;
    table.insert("model".into(), toml::Value::Table(as_table));
    Ok(())
}

/// The network of a `[model]` table: its `kind`, its preset, for DualPoseNet its variant, then
/// its other keys.
fn resolve_model(model: &toml::Table) -> Result<ModelConfig> {
    match model.get("kind").map(|v| v.as_str()) {
        None | Some(Some("dualposenet")) => {
            resolve_dualposenet(model).map(ModelConfig::DualPoseNet)
        }
        Some(Some("vinet")) => resolve_vinet(model).map(ModelConfig::VINet),
        Some(_) => fail!(Config["model.kind"];
            "model.kind = {}: expected one of {}",
            model.get("kind").map(|v| v.to_string()).unwrap_or_default(),
            ModelConfig::KINDS.join(", ")
        ),
    }
}

/// VI-Net's `[model]`: a preset (`paper`, `small`), then any [`VINetConfig`] field.
fn resolve_vinet(model: &toml::Table) -> Result<VINetConfig> {
    let preset = model.get("preset").map_or(Some("paper"), |v| v.as_str());
    let Some(base) = preset.and_then(VINetConfig::preset) else {
        fail!(Config["model.preset"];
            "model.preset = {}: expected one of {} for kind = \"vinet\"",
            model.get("preset").map(|v| v.to_string()).unwrap_or_default(),
            VINetConfig::PRESETS.join(", ")
        )
    };
    let config: VINetConfig = override_fields(&base, model, &["kind", "preset"], "model")?;
    config
        .validate()
        .map_err(|e| TrainError::config("model", format!("[model]: {e}")))?;
    Ok(config)
}

/// `base` with the keys of `model` (other than `skip`) over its fields; an unknown key is an
/// error that lists the known ones.
fn override_fields<T>(base: &T, model: &toml::Table, skip: &[&str], section: &str) -> Result<T>
where
    T: Serialize + serde::de::DeserializeOwned,
{
    let mut fields = toml::Table::try_from(base)
        .map_err(|e| TrainError::config(section, format!("{section} preset as TOML: {e}")))?;
    for (key, value) in model {
        if skip.contains(&key.as_str()) {
            continue;
        }
        if !fields.contains_key(key) {
            let mut known: Vec<&str> = fields.keys().map(String::as_str).collect();
            known.sort();
            fail!(Config[format!("{section}.{key}")];
                "unknown key {section}.{key}; known: {}, {}",
                skip.join(", "),
                known.join(", ")
            );
        }
        fields.insert(key.clone(), value.clone());
    }
    toml::Value::Table(fields)
        .try_into()
        .map_err(|e| TrainError::config(section, format!("invalid value in [{section}]: {e}")))
}

/// Replaces `[vinet.ts]`'s `preset` and network keys by the whole network (`network`), as
/// [`resolve_model_section`] does for `[model]`; a section already resolved keeps its network.
pub(super) fn resolve_ts_section(table: &mut toml::Table) -> Result<()> {
    let Some(toml::Value::Table(vinet)) = table.get_mut("vinet") else {
        return Ok(());
    };
    let ts = match vinet.get("ts") {
        None => toml::Table::new(),
        Some(toml::Value::Table(ts)) => ts.clone(),
        Some(other) => fail!(Config["vinet.ts"]; "[vinet.ts] must be a table, not {other}"),
    };
    let mut section = toml::Table::new();
    let mut overrides = toml::Table::new();
    for (key, value) in &ts {
        match key.as_str() {
            "enabled" | "steps" | "preset" | "network" => {
                section.insert(key.clone(), value.clone())
            }
            _ => overrides.insert(key.clone(), value.clone()),
        };
    }
    let base = match (section.remove("network"), section.remove("preset")) {
        (Some(_), Some(_)) => {
            fail!(Config["vinet.ts"]; "[vinet.ts] has both a preset and a resolved network; keep one")
        }
        (Some(network), None) => network.try_into::<TsNetConfig>().map_err(|e| {
            TrainError::config("vinet.ts.network", format!("invalid vinet.ts.network: {e}"))
        })?,
        (None, preset) => {
            let name = preset.as_ref().map_or(Some("paper"), |v| v.as_str());
            name.and_then(TsNetConfig::preset).ok_or_else(|| {
                TrainError::config(
                    "vinet.ts.preset",
                    format!(
                        "vinet.ts.preset = {}: expected paper or small",
                        preset.map(|v| v.to_string()).unwrap_or_default()
                    ),
                )
            })?
        }
    };
    let network: TsNetConfig = override_fields(
        &base,
        &overrides,
        &["enabled", "steps", "preset"],
        "vinet.ts",
    )?;
    network
        .validate()
        .map_err(|e| TrainError::config("vinet.ts", format!("[vinet.ts]: {e}")))?;
    let as_table = toml::Table::try_from(&network)
        .map_err(|e| TrainError::config("vinet.ts", format!("vinet.ts network as TOML: {e}")))?;
    section.insert("network".into(), toml::Value::Table(as_table));
    vinet.insert("ts".into(), toml::Value::Table(section));
    Ok(())
}

/// DualPoseNet's `[model]`: its preset, then its variant, then its other keys.
fn resolve_dualposenet(model: &toml::Table) -> Result<DualPoseNetConfig> {
    let preset = match model.get("preset") {
        None => Some("paper"),
        Some(value) => value.as_str(),
    };
    let Some(mut base) = preset.and_then(DualPoseNetConfig::preset) else {
        let given = model.get("preset").map(|v| v.to_string());
        fail!(Config["model.preset"];
            "model.preset = {}: expected one of {}",
            given.unwrap_or_default(),
            DualPoseNetConfig::PRESETS.join(", ")
        )
    };
    match model.get("variant") {
        None => {}
        Some(value) => match value.as_str() {
            Some("full") => {}
            Some("no_implicit") => base.implicit = false,
            Some("early_fusion") => base.encoder = dualpose_model::EncoderVariant::EarlyFusion,
            Some("late_fusion") => base.encoder = dualpose_model::EncoderVariant::LateFusion,
            _ => fail!(Config["model.variant"];
                "model.variant = {value}: expected full, no_implicit, early_fusion or late_fusion"
            ),
        },
    }
    let config: DualPoseNetConfig =
        override_fields(&base, model, &["kind", "preset", "variant"], "model")?;
    config
        .plan()
        .map_err(|e| TrainError::config("model", format!("[model]: {e}")))?;
    Ok(config)
}
