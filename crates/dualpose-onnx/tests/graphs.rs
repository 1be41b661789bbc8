//! The exported graphs of every network, small presets: parsed back, wired, with the inputs,
//! outputs, dynamic dimensions, opset and metadata they promise.

use burn::prelude::*;
use dualpose_model::DualPoseNetConfig;
use dualpose_model::config::{EncoderVariant, FusionReduce};
use dualpose_model::vinet::VINetConfig;
use dualpose_model::vinet::pointnet::TsNetConfig;
use dualpose_onnx::{Metadata, check_wiring, from_bytes, to_bytes};
use onnx_protobuf::{ModelProto, ValueInfoProto};

fn device() -> Device {
    Device::flex()
}

fn round_trip(model: ModelProto) -> ModelProto {
    let bytes = to_bytes(&model).expect("encodes");
    let parsed = from_bytes(&bytes).expect("parses");
    check_wiring(&parsed).expect("wired");
    parsed
}

fn names(values: &[ValueInfoProto]) -> Vec<String> {
    values.iter().map(|v| v.name.clone()).collect()
}

/// The dimensions of a value, symbolic ones by name.
fn dims(value: &ValueInfoProto) -> Vec<String> {
    let tensor = value.type_.tensor_type();
    tensor
        .shape
        .dim
        .iter()
        .map(|d| {
            if d.has_dim_param() {
                d.dim_param().to_string()
            } else {
                d.dim_value().to_string()
            }
        })
        .collect()
}

#[test]
fn dualposenet_has_its_inputs_outputs_and_metadata() {
    let config = DualPoseNetConfig::small();
    let net = config.init_seeded(0, &device()).expect("builds");
    let meta = Metadata::default().with("kind", "dualposenet");
    let model =
        round_trip(dualpose_onnx::dualposenet_model(&net, &config, &meta).expect("exports"));
    assert_eq!((model.ir_version, model.opset_import[0].version), (8, 17));
    let graph = model.graph.as_ref().expect("graph");
    assert_eq!(names(&graph.input), ["dis", "rgb", "points"]);
    assert_eq!(
        names(&graph.output),
        ["quaternion", "translation", "size", "feature", "canonical"]
    );
    assert_eq!(dims(&graph.input[0]), ["batch", "32", "32", "1"]);
    assert_eq!(dims(&graph.input[2]), ["batch", "points", "3"]);
    assert_eq!(dims(&graph.output[3]), ["batch", "64"]);
    assert_eq!(model.metadata_props[0].value, "dualposenet");
    // The transform tables are shared by the layers of one grid, stored once.
    let tables = graph
        .initializer
        .iter()
        .filter(|t| t.name.starts_with("sphere.32."))
        .count();
    assert_eq!(tables, 4);
}

#[test]
fn the_ablation_encoders_and_the_dense_transform_export_wired() {
    for (variant, reduce) in [
        (EncoderVariant::EarlyFusion, FusionReduce::Avg),
        (EncoderVariant::LateFusion, FusionReduce::Cat),
    ] {
        let config = DualPoseNetConfig::small()
            .with_encoder(variant)
            .with_reduce(reduce)
            .with_implicit(false)
            .with_transform(dualpose_sphere::TransformKind::Dense);
        let net = config.init_seeded(1, &device()).expect("builds");
        let model = round_trip(
            dualpose_onnx::dualposenet_model(&net, &config, &Metadata::default()).expect("exports"),
        );
        let graph = model.graph.as_ref().expect("graph");
        assert_eq!(names(&graph.input), ["dis", "rgb"], "{variant:?}");
        assert!(
            graph
                .initializer
                .iter()
                .any(|t| t.name == "sphere.32.analysis_t")
        );
    }
}

#[test]
fn vinet_stores_a_resampling_table_for_every_viewpoint_bin() {
    let config = VINetConfig::small();
    let net = config.init_seeded(0, &device()).expect("builds");
    let model = round_trip(
        dualpose_onnx::vinet_model(&net, &config, &Metadata::default()).expect("exports"),
    );
    let graph = model.graph.as_ref().expect("graph");
    assert_eq!(names(&graph.input), ["dis", "rgb"]);
    assert_eq!(
        names(&graph.output),
        [
            "rotation",
            "azimuth_logits",
            "colatitude_logits",
            "viewpoint",
            "in_plane",
            "bins"
        ]
    );
    let m = config.bins() as i64;
    let index = graph
        .initializer
        .iter()
        .find(|t| t.name == "in_plane.resample_index")
        .expect("the table");
    assert_eq!(index.dims, [m * m, 3 * m * m]);
}

#[test]
fn the_translation_and_size_network_takes_its_neighbourhoods_as_inputs() {
    let config = TsNetConfig::small();
    let net = config.init_seeded(0, &device()).expect("builds");
    let model =
        round_trip(dualpose_onnx::ts_model(&net, &config, &Metadata::default()).expect("exports"));
    let graph = model.graph.as_ref().expect("graph");
    let inputs = names(&graph.input);
    let levels = config.centres.len();
    assert_eq!(inputs.len(), 3 + 4 * levels + 2 * levels);
    assert!(inputs.contains(&"grouping.3.1.offsets".to_string()));
    assert!(inputs.contains(&"propagation.0.weights".to_string()));
    // One symbolic name per size: the groupings of different levels differ in length.
    let grouped: std::collections::HashSet<String> = graph
        .input
        .iter()
        .filter(|v| v.name.starts_with("grouping.") && v.name.ends_with(".rows"))
        .map(|v| dims(v)[0].clone())
        .collect();
    assert_eq!(grouped.len(), 2 * levels);
}

#[test]
fn a_miswired_graph_is_refused() {
    let config = TsNetConfig::small();
    let net = config.init_seeded(0, &device()).expect("builds");
    let mut model = dualpose_onnx::ts_model(&net, &config, &Metadata::default()).expect("exports");
    let graph = model.graph.as_mut().expect("graph");
    graph.node[3].input[0] = "nowhere".into();
    let message = check_wiring(&model).expect_err("refused").to_string();
    assert!(message.contains("reads \"nowhere\""), "{message}");
}

#[test]
fn the_second_stage_refiner_exports_one_iteration() {
    let config = dualpose_model::iterative::ResidualRefinerConfig {
        feature_dim: 16,
        point_widths: vec![8, 12],
        head_widths: vec![10],
    };
    let refiner = config.init_seeded(0, &device()).expect("builds");
    let model = round_trip(
        dualpose_onnx::iterative_model(&refiner, &Metadata::default()).expect("exports"),
    );
    let graph = model.graph.as_ref().expect("graph");
    assert_eq!(names(&graph.input), ["points", "feature"]);
    assert_eq!(
        names(&graph.output),
        ["delta_rotation", "delta_translation"]
    );
    assert_eq!(dims(&graph.input[1]), ["batch", "16"]);
    assert_eq!(dims(&graph.output[0]), ["batch", "3", "3"]);
}
