//! V4L2 frame grabbing (feature `v4l2`): a video digitiser or USB capture stick carrying
//! the scanner's video output, as the paper's system grabbed video with a digitiser board.
//! Frames are converted to 8-bit luminance (GREY as is, YUYV by taking Y).

use std::sync::atomic::{AtomicBool, Ordering};

use v4l::buffer::Type;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;

use crate::arm::Clock;
use crate::frame::Frame;
use crate::scanner::FrameSource;

/// A V4L2 capture device as a frame source.
pub struct V4l2Source {
    stream: v4l::io::mmap::Stream<'static>,
    width: usize,
    height: usize,
    stride: usize,
    yuyv: bool,
    clock: Clock,
    index: u64,
}

/// Why a device could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum V4l2Error {
    /// The device refused.
    #[error("{path}: {source}")]
    Device {
        /// Device path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Neither GREY nor YUYV could be negotiated.
    #[error("{path}: pixel format {fourcc} is neither GREY nor YUYV")]
    Format {
        /// Device path.
        path: String,
        /// What the driver offered.
        fourcc: String,
    },
}

impl V4l2Source {
    /// Opens `path` (e.g. /dev/video0) at the requested size (the driver may adjust it).
    pub fn open(path: &str, width: u32, height: u32, clock: Clock) -> Result<Self, V4l2Error> {
        let err = |source| V4l2Error::Device { path: path.to_string(), source };
        let dev = v4l::Device::with_path(path).map_err(err)?;
        let mut fmt = dev.format().map_err(err)?;
        fmt.width = width;
        fmt.height = height;
        fmt.fourcc = v4l::FourCC::new(b"GREY");
        let mut fmt = dev.set_format(&fmt).map_err(err)?;
        if fmt.fourcc != v4l::FourCC::new(b"GREY") {
            fmt.fourcc = v4l::FourCC::new(b"YUYV");
            fmt = dev.set_format(&fmt).map_err(err)?;
        }
        let yuyv = fmt.fourcc == v4l::FourCC::new(b"YUYV");
        if !yuyv && fmt.fourcc != v4l::FourCC::new(b"GREY") {
            return Err(V4l2Error::Format { path: path.to_string(), fourcc: fmt.fourcc.to_string() });
        }
        let stream = v4l::io::mmap::Stream::with_buffers(&dev, Type::VideoCapture, 4).map_err(err)?;
        Ok(V4l2Source {
            stream,
            width: fmt.width as usize,
            height: fmt.height as usize,
            stride: fmt.stride as usize,
            yuyv,
            clock,
            index: 0,
        })
    }
}

impl FrameSource for V4l2Source {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Frame> {
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        let (buf, _meta) = match self.stream.next() {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!("V4L2 capture failed: {e}");
                return None;
            }
        };
        let time_secs = self.clock.now_secs();
        let (w, h) = (self.width, self.height);
        let bytes_per_px = if self.yuyv { 2 } else { 1 };
        let stride = self.stride.max(w * bytes_per_px);
        let mut pixels = Vec::with_capacity(w * h);
        for j in 0..h {
            let row = buf.get(j * stride..j * stride + w * bytes_per_px)?;
            if self.yuyv {
                pixels.extend(row.iter().step_by(2));
            } else {
                pixels.extend_from_slice(row);
            }
        }
        self.index += 1;
        Some(Frame { number: self.index - 1, time_secs, width: w, height: h, pixels, reference_from_image: None })
    }
}
