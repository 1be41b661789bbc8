//! A small builder of ONNX graphs over the `onnx-protobuf` messages: named inputs with symbolic
//! dimensions, weights as initializers, one method per operator the networks use.

use burn::prelude::*;
use onnx_protobuf::attribute_proto::AttributeType;
use onnx_protobuf::tensor_proto::DataType;
use onnx_protobuf::tensor_shape_proto::Dimension;
use onnx_protobuf::type_proto::Tensor as TensorType;
use onnx_protobuf::{
    AttributeProto, GraphProto, NodeProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

use crate::OnnxError;

/// A tensor of the graph, by its name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Value(String);

impl Value {
    /// The tensor's name in the graph.
    pub fn name(&self) -> &str {
        &self.0
    }
}

/// One dimension of a graph input or output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A size given when the graph runs (`"batch"`, `"points"`); one name, one size.
    Named(String),
}

impl Dim {
    /// A named dimension.
    pub fn named(name: impl Into<String>) -> Self {
        Dim::Named(name.into())
    }
}

/// The element type of a graph input or output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Elem {
    /// float32.
    F32,
    /// int64.
    I64,
}

impl Elem {
    fn code(self) -> i32 {
        match self {
            Elem::F32 => DataType::FLOAT as i32,
            Elem::I64 => DataType::INT64 as i32,
        }
    }
}

/// An attribute of a node.
pub enum Attr {
    /// One integer.
    Int(&'static str, i64),
    /// Integers.
    Ints(&'static str, Vec<i64>),
    /// One float.
    Float(&'static str, f32),
}

impl Attr {
    fn proto(self) -> AttributeProto {
        let mut a = AttributeProto::new();
        match self {
            Attr::Int(name, v) => {
                a.name = name.into();
                a.type_ = AttributeType::INT.into();
                a.i = v;
            }
            Attr::Ints(name, v) => {
                a.name = name.into();
                a.type_ = AttributeType::INTS.into();
                a.ints = v;
            }
            Attr::Float(name, v) => {
                a.name = name.into();
                a.type_ = AttributeType::FLOAT.into();
                a.f = v;
            }
        }
        a
    }
}

/// A graph being built.
#[derive(Debug, Default)]
pub struct Graph {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    inputs: Vec<ValueInfoProto>,
    outputs: Vec<ValueInfoProto>,
    /// Initializer names, so that a table shared by several layers is stored once.
    names: std::collections::HashSet<String>,
    /// The part of the network the next nodes belong to (a prefix of their names, which
    /// runtimes' profiles show).
    scope: String,
    count: usize,
}

fn value_info(name: &str, elem: Elem, dims: &[Dim]) -> ValueInfoProto {
    let mut shape = TensorShapeProto::new();
    for d in dims {
        let mut dim = Dimension::new();
        match d {
            Dim::Fixed(n) => dim.set_dim_value(*n as i64),
            Dim::Named(s) => dim.set_dim_param(s.clone()),
        }
        shape.dim.push(dim);
    }
    let mut tensor = TensorType::new();
    tensor.elem_type = elem.code();
    tensor.shape = Some(shape).into();
    let mut ty = TypeProto::new();
    ty.set_tensor_type(tensor);
    let mut info = ValueInfoProto::new();
    info.name = name.to_string();
    info.type_ = Some(ty).into();
    info
}

/// The float32 values of a Burn tensor, row-major.
pub fn host_values<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, OnnxError> {
    t.into_data()
        .try_to_vec_as::<f32>()
        .map_err(|e| OnnxError::Read(format!("{e:?}")))
}

impl Graph {
    /// A graph input of `elem` and `dims`.
    pub fn input(&mut self, name: &str, elem: Elem, dims: &[Dim]) -> Value {
        self.inputs.push(value_info(name, elem, dims));
        Value(name.to_string())
    }

    /// Declares `value` a graph output called `name` (through an `Identity`).
    pub fn output(&mut self, value: &Value, name: &str, elem: Elem, dims: &[Dim]) {
        self.node("Identity", &[value], vec![], &[name]);
        self.outputs.push(value_info(name, elem, dims));
    }

    /// A float32 graph output `[batch, width]` of `value`.
    pub fn output_rows(&mut self, value: &Value, name: &str, width: usize) {
        self.output(
            value,
            name,
            Elem::F32,
            &[Dim::named("batch"), Dim::Fixed(width)],
        );
    }

    /// An initializer `name` of `shape` with its little-endian bytes `raw` (stored once: a
    /// name already stored is returned as it is).
    fn initializer(&mut self, name: &str, dtype: DataType, shape: &[usize], raw: Vec<u8>) -> Value {
        if self.names.insert(name.to_string()) {
            let mut t = TensorProto::new();
            t.name = name.to_string();
            t.data_type = dtype as i32;
            t.dims = shape.iter().map(|&d| d as i64).collect();
            t.raw_data = raw;
            self.initializers.push(t);
        }
        Value(name.to_string())
    }

    /// A float32 initializer `name` of `shape` holding `values`.
    pub fn constant(&mut self, name: &str, values: &[f32], shape: &[usize]) -> Value {
        let raw = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.initializer(name, DataType::FLOAT, shape, raw)
    }

    /// A float32 initializer from host f64 values (converted as the Burn constants are).
    pub fn constant_f64(&mut self, name: &str, values: &[f64], shape: &[usize]) -> Value {
        let values: Vec<f32> = values.iter().map(|&v| v as f32).collect();
        self.constant(name, &values, shape)
    }

    /// An int64 initializer.
    pub fn int64s(&mut self, name: &str, values: &[i64], shape: &[usize]) -> Value {
        let raw = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.initializer(name, DataType::INT64, shape, raw)
    }

    /// An int32 initializer.
    pub fn int32s(&mut self, name: &str, values: &[i32], shape: &[usize]) -> Value {
        let raw = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.initializer(name, DataType::INT32, shape, raw)
    }

    /// A weight of the network as an initializer `name`, with its Burn shape.
    pub fn weight<const D: usize>(&mut self, name: &str, t: Tensor<D>) -> Result<Value, OnnxError> {
        let shape = t.dims();
        let values = host_values(t)?;
        Ok(self.constant(name, &values, &shape))
    }

    /// A 1-D int64 constant (shapes, axes, slice bounds), named after its use.
    pub fn ints(&mut self, values: &[i64]) -> Value {
        let name = self.fresh("const");
        self.int64s(&name, values, &[values.len()])
    }

    /// A scalar float32 constant.
    pub fn scalar(&mut self, value: f32) -> Value {
        let name = self.fresh("scalar");
        self.constant(&name, &[value], &[])
    }

    fn fresh(&mut self, hint: &str) -> String {
        self.count += 1;
        format!("{hint}_{}", self.count)
    }

    /// Names the nodes added from now on `scope/...` (`spherical`, `aggregation`, ...).
    pub fn scope(&mut self, scope: &str) {
        self.scope = scope.to_string();
    }

    fn node(&mut self, op: &str, inputs: &[&Value], attrs: Vec<Attr>, outputs: &[&str]) {
        let mut n = NodeProto::new();
        n.op_type = op.to_string();
        n.name = if self.scope.is_empty() {
            format!("{op}_{}", self.nodes.len())
        } else {
            format!("{}/{op}_{}", self.scope, self.nodes.len())
        };
        n.input = inputs.iter().map(|v| v.0.clone()).collect();
        n.output = outputs.iter().map(|s| s.to_string()).collect();
        n.attribute = attrs.into_iter().map(Attr::proto).collect();
        self.nodes.push(n);
    }

    /// A node of `op` with one output.
    pub fn op(&mut self, op: &str, inputs: &[&Value], attrs: Vec<Attr>) -> Value {
        let out = self.fresh(&op.to_lowercase());
        self.node(op, inputs, attrs, &[&out]);
        Value(out)
    }

    /// The finished graph called `name`.
    pub fn finish(self, name: &str) -> GraphProto {
        let mut g = GraphProto::new();
        g.name = name.to_string();
        g.node = self.nodes;
        g.initializer = self.initializers;
        g.input = self.inputs;
        g.output = self.outputs;
        g
    }
}

/// The operators, one method each (opset 17 forms).
impl Graph {
    /// `a + b` (broadcasting).
    pub fn add(&mut self, a: &Value, b: &Value) -> Value {
        self.op("Add", &[a, b], vec![])
    }

    /// `a - b`.
    pub fn sub(&mut self, a: &Value, b: &Value) -> Value {
        self.op("Sub", &[a, b], vec![])
    }

    /// `a * b`.
    pub fn mul(&mut self, a: &Value, b: &Value) -> Value {
        self.op("Mul", &[a, b], vec![])
    }

    /// `a / b`.
    pub fn div(&mut self, a: &Value, b: &Value) -> Value {
        self.op("Div", &[a, b], vec![])
    }

    /// The (broadcasting) matrix product.
    pub fn matmul(&mut self, a: &Value, b: &Value) -> Value {
        self.op("MatMul", &[a, b], vec![])
    }

    /// `x` reshaped to `shape` (0 keeps the input's dimension, -1 is inferred).
    pub fn reshape(&mut self, x: &Value, shape: &[i64]) -> Value {
        let shape = self.ints(shape);
        self.op("Reshape", &[x, &shape], vec![])
    }

    /// `x` with its axes permuted.
    pub fn transpose(&mut self, x: &Value, perm: &[i64]) -> Value {
        self.op("Transpose", &[x], vec![Attr::Ints("perm", perm.to_vec())])
    }

    /// The values side by side along `axis`.
    pub fn concat(&mut self, values: &[&Value], axis: i64) -> Value {
        self.op("Concat", values, vec![Attr::Int("axis", axis)])
    }

    /// `x[start..end]` along `axis`.
    pub fn narrow(&mut self, x: &Value, axis: i64, start: usize, end: usize) -> Value {
        let starts = self.ints(&[start as i64]);
        let ends = self.ints(&[end as i64]);
        let axes = self.ints(&[axis]);
        self.op("Slice", &[x, &starts, &ends, &axes], vec![])
    }

    /// `x` reversed along `axis`.
    pub fn flip(&mut self, x: &Value, axis: i64) -> Value {
        let starts = self.ints(&[-1]);
        let ends = self.ints(&[i64::MIN]);
        let axes = self.ints(&[axis]);
        let steps = self.ints(&[-1]);
        self.op("Slice", &[x, &starts, &ends, &axes, &steps], vec![])
    }

    /// The sum over `axes`.
    pub fn reduce_sum(&mut self, x: &Value, axes: &[i64], keep: bool) -> Value {
        let axes = self.ints(axes);
        self.op(
            "ReduceSum",
            &[x, &axes],
            vec![Attr::Int("keepdims", i64::from(keep))],
        )
    }

    /// The mean over `axes`.
    pub fn reduce_mean(&mut self, x: &Value, axes: &[i64], keep: bool) -> Value {
        self.op(
            "ReduceMean",
            &[x],
            vec![
                Attr::Ints("axes", axes.to_vec()),
                Attr::Int("keepdims", i64::from(keep)),
            ],
        )
    }

    /// The maximum over `axes`.
    pub fn reduce_max(&mut self, x: &Value, axes: &[i64], keep: bool) -> Value {
        self.op(
            "ReduceMax",
            &[x],
            vec![
                Attr::Ints("axes", axes.to_vec()),
                Attr::Int("keepdims", i64::from(keep)),
            ],
        )
    }

    /// The element-wise maximum of the values.
    pub fn max(&mut self, values: &[&Value]) -> Value {
        self.op("Max", values, vec![])
    }

    /// `max(x, 0)`.
    pub fn relu(&mut self, x: &Value) -> Value {
        self.op("Relu", &[x], vec![])
    }

    /// Leaky ReLU of `slope`.
    pub fn leaky_relu(&mut self, x: &Value, slope: f64) -> Value {
        self.op("LeakyRelu", &[x], vec![Attr::Float("alpha", slope as f32)])
    }

    /// `x @ weight + bias` for a Burn `Linear` (weight `[d_in, d_out]`).
    pub fn linear(
        &mut self,
        name: &str,
        x: &Value,
        layer: &burn::nn::Linear,
    ) -> Result<Value, OnnxError> {
        let w = self.weight(&format!("{name}.weight"), layer.weight.val())?;
        let y = self.matmul(x, &w);
        Ok(match &layer.bias {
            Some(b) => {
                let b = self.weight(&format!("{name}.bias"), b.val())?;
                self.add(&y, &b)
            }
            None => y,
        })
    }

    /// Inference batch normalisation (running statistics) of a Burn `BatchNorm` on `[N, C, ...]`.
    pub fn batch_norm(
        &mut self,
        name: &str,
        x: &Value,
        bn: &burn::nn::BatchNorm,
    ) -> Result<Value, OnnxError> {
        let scale = self.weight(&format!("{name}.gamma"), bn.gamma.val())?;
        let bias = self.weight(&format!("{name}.beta"), bn.beta.val())?;
        let mean = self.weight(&format!("{name}.running_mean"), bn.running_mean.value())?;
        let var = self.weight(&format!("{name}.running_var"), bn.running_var.value())?;
        Ok(self.op(
            "BatchNormalization",
            &[x, &scale, &bias, &mean, &var],
            vec![Attr::Float("epsilon", bn.epsilon as f32)],
        ))
    }

    /// A 2-D convolution of a Burn `Conv2d` (`[B, C, H, W]`) with `pads` cells each side.
    pub fn conv2d(
        &mut self,
        name: &str,
        x: &Value,
        conv: &burn::nn::conv::Conv2d,
        pads: usize,
    ) -> Result<Value, OnnxError> {
        let [_, _, kh, kw] = conv.weight.dims();
        let w = self.weight(&format!("{name}.weight"), conv.weight.val())?;
        let mut inputs = vec![x.clone(), w];
        if let Some(b) = &conv.bias {
            inputs.push(self.weight(&format!("{name}.bias"), b.val())?);
        }
        let refs: Vec<&Value> = inputs.iter().collect();
        let p = pads as i64;
        Ok(self.op(
            "Conv",
            &refs,
            vec![
                Attr::Ints("kernel_shape", vec![kh as i64, kw as i64]),
                Attr::Ints("strides", conv.stride.iter().map(|&s| s as i64).collect()),
                Attr::Ints("pads", vec![p, p, p, p]),
            ],
        ))
    }

    /// A pointwise 1-D convolution of a Burn `Conv1d` (`[B, C, L]`).
    pub fn conv1d(
        &mut self,
        name: &str,
        x: &Value,
        conv: &burn::nn::conv::Conv1d,
    ) -> Result<Value, OnnxError> {
        let [_, _, k] = conv.weight.dims();
        let w = self.weight(&format!("{name}.weight"), conv.weight.val())?;
        let mut inputs = vec![x.clone(), w];
        if let Some(b) = &conv.bias {
            inputs.push(self.weight(&format!("{name}.bias"), b.val())?);
        }
        let refs: Vec<&Value> = inputs.iter().collect();
        Ok(self.op(
            "Conv",
            &refs,
            vec![Attr::Ints("kernel_shape", vec![k as i64])],
        ))
    }

    /// Rows `indices` (int64) of `data` along `axis`.
    pub fn gather(&mut self, data: &Value, indices: &Value, axis: i64) -> Value {
        self.op("Gather", &[data, indices], vec![Attr::Int("axis", axis)])
    }

    /// `x` with size-1 axes inserted at `axes`.
    pub fn unsqueeze(&mut self, x: &Value, axes: &[i64]) -> Value {
        let axes = self.ints(axes);
        self.op("Unsqueeze", &[x, &axes], vec![])
    }
}
