//! Camera frames.

use crate::codec::{CodecError, Validate};
use serde::{Deserialize, Serialize};

/// Pixel layout of [`Frame::data`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelEncoding {
    /// 8-bit RGB, row-major, top row first, 3 bytes per pixel, no padding.
    Rgb8,
}

impl PixelEncoding {
    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelEncoding::Rgb8 => 3,
        }
    }
}

/// One image of one camera.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Frame {
    /// Camera name (the MJCF camera name in simulation, a configured name for real cameras).
    pub camera: String,
    /// Frame counter of this camera, starting at 0.
    pub seq: u64,
    /// Capture time in nanoseconds (simulation time in simulation, wall clock otherwise).
    pub stamp_ns: u64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel layout.
    pub encoding: PixelEncoding,
    /// Pixel bytes, `width * height * bytes_per_pixel` long.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl Frame {
    /// An RGB8 frame; checks that `data` has `width * height * 3` bytes.
    pub fn rgb8(
        camera: impl Into<String>,
        seq: u64,
        stamp_ns: u64,
        width: u32,
        height: u32,
        data: Vec<u8>,
    ) -> Result<Self, CodecError> {
        let frame = Frame {
            camera: camera.into(),
            seq,
            stamp_ns,
            width,
            height,
            encoding: PixelEncoding::Rgb8,
            data,
        };
        frame.validate()?;
        Ok(frame)
    }
}

impl Validate for Frame {
    fn validate(&self) -> Result<(), CodecError> {
        let expected = self.width as usize * self.height as usize * self.encoding.bytes_per_pixel();
        if self.width == 0 || self.height == 0 {
            return Err(CodecError::Invalid {
                type_name: "Frame",
                reason: format!("empty image {}x{}", self.width, self.height),
            });
        }
        if self.data.len() != expected {
            return Err(CodecError::Invalid {
                type_name: "Frame",
                reason: format!(
                    "{}x{} {:?} needs {expected} bytes, got {}",
                    self.width,
                    self.height,
                    self.encoding,
                    self.data.len()
                ),
            });
        }
        Ok(())
    }
}
