//! Camera frames from other formats: encoded images (PNG, JPEG) and raw pixel buffers in the
//! encodings ROS 2 and Foxglove use, all turned into packed RGB8 at the dataset's frame size.

/// Why a frame could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("cannot decode image: {0}")]
    Image(#[from] image::ImageError),
    #[error("pixel encoding `{0}` is not supported (rgb8, bgr8, rgba8, bgra8, mono8)")]
    Encoding(String),
    #[error(
        "{width}x{height} {encoding} image with step {step} needs {needs} bytes, the message has {has}"
    )]
    Short {
        width: u32,
        height: u32,
        encoding: String,
        step: usize,
        needs: usize,
        has: usize,
    },
    #[error("no frames")]
    Empty,
    #[error(
        "frame {index} is {}x{}, frame 0 {}x{}: set `image_size` to resize them",
        size[0], size[1], first[0], first[1]
    )]
    Sizes {
        index: usize,
        size: [u32; 2],
        first: [u32; 2],
    },
}

/// A decoded RGB8 frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Rgb {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

impl Rgb {
    /// Resized to `size` (`[height, width]`) with a triangle filter, or unchanged without one.
    /// Frames are resized, not cropped: crop upstream when the aspect ratio matters.
    pub fn fit(self, size: Option<[u32; 2]>) -> Rgb {
        let Some([height, width]) = size else {
            return self;
        };
        if self.width == width && self.height == height {
            return self;
        }
        let Some(buffer) = image::RgbImage::from_raw(self.width, self.height, self.pixels) else {
            unreachable!("an Rgb always holds width x height x 3 bytes")
        };
        let resized = image::imageops::resize(
            &buffer,
            width,
            height,
            image::imageops::FilterType::Triangle,
        );
        Rgb {
            width,
            height,
            pixels: resized.into_raw(),
        }
    }
}

/// The `[height, width]` every frame shares.
pub fn common_size(images: &[Rgb]) -> Result<[u32; 2], FrameError> {
    let first = images.first().ok_or(FrameError::Empty)?;
    let size = [first.height, first.width];
    match images.iter().position(|i| [i.height, i.width] != size) {
        Some(index) => Err(FrameError::Sizes {
            index,
            size: [images[index].height, images[index].width],
            first: size,
        }),
        None => Ok(size),
    }
}

/// Decodes a PNG or JPEG (the format is sniffed from the bytes).
pub fn decode(bytes: &[u8]) -> Result<Rgb, FrameError> {
    let rgb = image::load_from_memory(bytes)?.into_rgb8();
    Ok(Rgb {
        width: rgb.width(),
        height: rgb.height(),
        pixels: rgb.into_raw(),
    })
}

/// Converts a raw buffer in a ROS 2 / Foxglove pixel `encoding` (`rgb8`, `bgr8`, `rgba8`,
/// `bgra8`, `mono8`) with rows of `step` bytes into RGB8.
pub fn from_raw(
    encoding: &str,
    width: u32,
    height: u32,
    step: u32,
    data: &[u8],
) -> Result<Rgb, FrameError> {
    let (channels, order): (usize, [usize; 3]) = match encoding {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" | "8UC1" => (1, [0, 0, 0]),
        other => return Err(FrameError::Encoding(other.to_owned())),
    };
    let (w, h, step) = (width as usize, height as usize, step as usize);
    let row = w * channels;
    let needs = step * h.saturating_sub(1) + row;
    if step < row || data.len() < needs {
        return Err(FrameError::Short {
            width,
            height,
            encoding: encoding.to_owned(),
            step,
            needs,
            has: data.len(),
        });
    }
    let mut pixels = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        let line = &data[y * step..y * step + row];
        for px in line.chunks_exact(channels) {
            pixels.extend(order.iter().map(|&c| px[c]));
        }
    }
    Ok(Rgb {
        width,
        height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_encodings_become_rgb() {
        // 2x1 pixels, rows padded to 8 bytes.
        let bgr = [3, 2, 1, 6, 5, 4, 0, 0];
        let rgb = from_raw("bgr8", 2, 1, 8, &bgr).unwrap();
        assert_eq!(rgb.pixels, vec![1, 2, 3, 4, 5, 6]);
        let mono = from_raw("mono8", 2, 1, 2, &[7, 9]).unwrap();
        assert_eq!(mono.pixels, vec![7, 7, 7, 9, 9, 9]);
        assert!(from_raw("rgb8", 2, 2, 6, &[0; 11]).is_err());
        assert!(from_raw("yuv422", 2, 1, 4, &[0; 4]).is_err());
    }

    #[test]
    fn png_decodes_and_resizes() {
        let pixels: Vec<u8> = (0..4 * 4 * 3).map(|i| (i * 5) as u8).collect();
        let png = crate::data::trajectory::encode_png(&pixels, 4, 4).unwrap();
        let rgb = decode(&png).unwrap();
        assert_eq!((rgb.width, rgb.height), (4, 4));
        assert_eq!(rgb.pixels, pixels);
        let small = rgb.fit(Some([2, 3]));
        assert_eq!((small.height, small.width, small.pixels.len()), (2, 3, 18));
        assert!(decode(b"not an image").is_err());
    }
}
