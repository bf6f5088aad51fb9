//! The in-memory image both MetaImage and NRRD read into: N-d, interleaved channels,
//! little-endian samples, with spacing, origin (first voxel's centre), direction cosines
//! and the header fields the format layer did not interpret (kept in file order).

/// Sample type of an image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ElementType {
    /// unsigned 8 bit
    U8,
    /// signed 8 bit
    I8,
    /// unsigned 16 bit
    U16,
    /// signed 16 bit
    I16,
    /// unsigned 32 bit
    U32,
    /// signed 32 bit
    I32,
    /// 32-bit float
    F32,
    /// 64-bit float
    F64,
}

impl ElementType {
    /// Bytes per sample.
    pub fn size(self) -> usize {
        match self {
            ElementType::U8 | ElementType::I8 => 1,
            ElementType::U16 | ElementType::I16 => 2,
            ElementType::U32 | ElementType::I32 | ElementType::F32 => 4,
            ElementType::F64 => 8,
        }
    }

    /// The MetaImage `ElementType` name.
    pub fn met_name(self) -> &'static str {
        match self {
            ElementType::U8 => "MET_UCHAR",
            ElementType::I8 => "MET_CHAR",
            ElementType::U16 => "MET_USHORT",
            ElementType::I16 => "MET_SHORT",
            ElementType::U32 => "MET_UINT",
            ElementType::I32 => "MET_INT",
            ElementType::F32 => "MET_FLOAT",
            ElementType::F64 => "MET_DOUBLE",
        }
    }

    /// Parses a MetaImage `ElementType` value.
    pub fn from_met(s: &str) -> Option<Self> {
        Some(match s {
            "MET_UCHAR" => ElementType::U8,
            "MET_CHAR" => ElementType::I8,
            "MET_USHORT" => ElementType::U16,
            "MET_SHORT" => ElementType::I16,
            "MET_UINT" => ElementType::U32,
            "MET_INT" => ElementType::I32,
            "MET_FLOAT" => ElementType::F32,
            "MET_DOUBLE" => ElementType::F64,
            _ => return None,
        })
    }

    /// The canonical NRRD `type` name.
    pub fn nrrd_name(self) -> &'static str {
        match self {
            ElementType::U8 => "uint8",
            ElementType::I8 => "int8",
            ElementType::U16 => "uint16",
            ElementType::I16 => "int16",
            ElementType::U32 => "uint32",
            ElementType::I32 => "int32",
            ElementType::F32 => "float",
            ElementType::F64 => "double",
        }
    }

    /// Parses any of NRRD's spellings of a `type`.
    pub fn from_nrrd(s: &str) -> Option<Self> {
        Some(match s {
            "uchar" | "unsigned char" | "uint8" | "uint8_t" => ElementType::U8,
            "signed char" | "int8" | "int8_t" => ElementType::I8,
            "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => ElementType::U16,
            "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => ElementType::I16,
            "uint" | "unsigned int" | "uint32" | "uint32_t" => ElementType::U32,
            "int" | "signed int" | "int32" | "int32_t" => ElementType::I32,
            "float" => ElementType::F32,
            "double" => ElementType::F64,
            _ => return None,
        })
    }
}

/// An N-dimensional image with interleaved channels. `data` holds little-endian samples,
/// x fastest: sample (x, y, z, c) is at `((z * ny + y) * nx + x) * channels + c`.
#[derive(Clone, Debug, PartialEq)]
pub struct RawImage {
    /// Size per axis.
    pub dims: Vec<usize>,
    /// Samples per pixel.
    pub channels: usize,
    /// Sample type.
    pub element: ElementType,
    /// Spacing per axis (mm).
    pub spacing_mm: Vec<f64>,
    /// Position of the first voxel's centre (mm).
    pub origin_mm: Vec<f64>,
    /// Direction cosines, axis after axis: `direction[axis * ndims + c]` is component `c` of
    /// axis `axis`'s unit vector (MetaImage `TransformMatrix` order; identity when absent).
    pub direction: Vec<f64>,
    /// Header fields not interpreted by the format layer, in file order.
    pub fields: Vec<(String, String)>,
    /// Little-endian samples.
    pub data: Vec<u8>,
}

impl RawImage {
    /// A new image of `dims` with identity geometry and the given samples.
    pub fn new(dims: Vec<usize>, channels: usize, element: ElementType, data: Vec<u8>) -> Self {
        let n = dims.len();
        let mut direction = vec![0.0; n * n];
        for i in 0..n {
            direction[i * n + i] = 1.0;
        }
        RawImage {
            spacing_mm: vec![1.0; n],
            origin_mm: vec![0.0; n],
            direction,
            dims,
            channels,
            element,
            fields: Vec::new(),
            data,
        }
    }

    /// A 3-D u8 volume.
    pub fn from_u8_volume(dims: [usize; 3], spacing_mm: [f64; 3], origin_mm: [f64; 3], data: Vec<u8>) -> Self {
        let mut im = RawImage::new(dims.to_vec(), 1, ElementType::U8, data);
        im.spacing_mm = spacing_mm.to_vec();
        im.origin_mm = origin_mm.to_vec();
        im
    }

    /// A 3-D u16 volume.
    pub fn from_u16_volume(dims: [usize; 3], spacing_mm: [f64; 3], origin_mm: [f64; 3], data: &[u16]) -> Self {
        let bytes = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut im = RawImage::new(dims.to_vec(), 1, ElementType::U16, bytes);
        im.spacing_mm = spacing_mm.to_vec();
        im.origin_mm = origin_mm.to_vec();
        im
    }

    /// A 3-D f32 volume.
    pub fn from_f32_volume(dims: [usize; 3], spacing_mm: [f64; 3], origin_mm: [f64; 3], data: &[f32]) -> Self {
        let bytes = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut im = RawImage::new(dims.to_vec(), 1, ElementType::F32, bytes);
        im.spacing_mm = spacing_mm.to_vec();
        im.origin_mm = origin_mm.to_vec();
        im
    }

    /// Number of samples the header promises (saturating, so huge headers cannot overflow).
    pub fn expected_samples(&self) -> Option<usize> {
        self.dims.iter().try_fold(self.channels, |n, &d| n.checked_mul(d))
    }

    /// Number of bytes the header promises.
    pub fn expected_bytes(&self) -> Option<usize> {
        self.expected_samples()?.checked_mul(self.element.size())
    }

    /// The value of an uninterpreted header field.
    pub fn field(&self, key: &str) -> Option<&str> {
        self.fields.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }

    /// Sets (or replaces) an uninterpreted header field.
    pub fn set_field(&mut self, key: &str, value: impl Into<String>) {
        let value = value.into();
        match self.fields.iter_mut().find(|(k, _)| k == key) {
            Some(kv) => kv.1 = value,
            None => self.fields.push((key.to_string(), value)),
        }
    }

    /// All samples converted to f64 (channel-interleaved).
    pub fn samples_f64(&self) -> Vec<f64> {
        let s = self.element.size();
        self.data
            .chunks_exact(s)
            .map(|b| match self.element {
                ElementType::U8 => b[0] as f64,
                ElementType::I8 => b[0] as i8 as f64,
                ElementType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
                ElementType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
                ElementType::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                ElementType::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                ElementType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                ElementType::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
            })
            .collect()
    }

    /// All samples as f32 (channel-interleaved).
    pub fn samples_f32(&self) -> Vec<f32> {
        match self.element {
            ElementType::F32 => {
                self.data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
            }
            _ => self.samples_f64().into_iter().map(|v| v as f32).collect(),
        }
    }

    /// Swaps byte order of every sample (for big-endian files).
    pub(crate) fn swap_bytes(&mut self) {
        let s = self.element.size();
        if s > 1 {
            for chunk in self.data.chunks_exact_mut(s) {
                chunk.reverse();
            }
        }
    }
}
