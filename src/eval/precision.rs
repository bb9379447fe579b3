//! The floating-point precision of a backend, as a type: the kernels are
//! specialised to it, `--verify` scales its tolerances by its epsilon, and
//! manifests and summaries record it ("f32" / "f64"). It lives outside the GPU
//! module because the CPU reference, the checkpoint and the summary speak of
//! it too.

/// Floating-point precision of a backend (the CPU reference is always F64),
/// written "f32" / "f64" in manifests, summaries and on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit: every adapter, roughly twice the throughput.
    F32,
    /// 64-bit: needs `Features::SHADER_F64`. The kernels use only + − × ÷,
    /// sqrt and abs, which are exact-rounded or reliable in f64 on Vulkan.
    F64,
}

impl Precision {
    /// "f32" or "f64".
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F64 => "f64",
        }
    }

    /// Machine epsilon of the precision.
    pub fn epsilon(self) -> f64 {
        match self {
            Precision::F32 => f64::from(f32::EPSILON),
            Precision::F64 => f64::EPSILON,
        }
    }

    /// Bytes per value.
    pub fn size(self) -> usize {
        match self {
            Precision::F32 => 4,
            Precision::F64 => 8,
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
