//! Camera frames.

use crate::codec::{CodecError, Message, Validate, check_key_name};
use crate::header::Header;
use serde::{Deserialize, Serialize};

/// Largest accepted width or height (pixels).
pub const MAX_IMAGE_SIDE_PX: u32 = 4096;

/// Pixel layout of [`Frame::data`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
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

/// One image of one camera. `header.seq` counts this camera's frames from 0; `header.stamp_ns`
/// is the capture time (simulation time in simulation).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Frame {
    /// Common header.
    pub header: Header,
    /// Camera name (the MJCF camera name in simulation, a configured name for real cameras).
    pub camera: String,
    /// Width in pixels (1 to [`MAX_IMAGE_SIDE_PX`]).
    pub width: u32,
    /// Height in pixels (1 to [`MAX_IMAGE_SIDE_PX`]).
    pub height: u32,
    /// Pixel layout.
    pub encoding: PixelEncoding,
    /// Pixel bytes, `width * height * bytes_per_pixel` long.
    #[serde(with = "serde_bytes")]
    #[schemars(schema_with = "crate::codec::byte_string_schema")]
    pub data: Vec<u8>,
}

impl Frame {
    /// An RGB8 frame; checks its size and names.
    pub fn rgb8(
        header: Header,
        camera: impl Into<String>,
        width: u32,
        height: u32,
        data: Vec<u8>,
    ) -> Result<Self, CodecError> {
        let frame = Frame {
            header,
            camera: camera.into(),
            width,
            height,
            encoding: PixelEncoding::Rgb8,
            data,
        };
        frame.validate()?;
        Ok(frame)
    }

    /// The number of bytes a `width x height` image of `encoding` has, if the size is allowed.
    pub fn expected_len(width: u32, height: u32, encoding: PixelEncoding) -> Option<usize> {
        if width == 0 || height == 0 || width > MAX_IMAGE_SIDE_PX || height > MAX_IMAGE_SIDE_PX {
            return None;
        }
        (width as usize)
            .checked_mul(height as usize)?
            .checked_mul(encoding.bytes_per_pixel())
    }
}

impl Validate for Frame {
    fn validate(&self) -> Result<(), CodecError> {
        self.header.validate("Frame")?;
        check_key_name("Frame", "camera", &self.camera)?;
        let Some(expected) = Frame::expected_len(self.width, self.height, self.encoding) else {
            return Err(CodecError::Invalid {
                type_name: "Frame",
                reason: format!(
                    "image size {}x{} is outside 1..={MAX_IMAGE_SIDE_PX} pixels per side",
                    self.width, self.height
                ),
            });
        };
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

impl Message for Frame {
    const NAME: &'static str = "Frame";
    fn header(&self) -> &Header {
        &self.header
    }
}
