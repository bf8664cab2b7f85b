use crate::SimError;
use std::path::Path;

/// An RGB image, 8 bits per channel, rows top to bottom.
#[derive(Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    /// `height * width * 3` bytes.
    pub pixels: Vec<u8>,
}

impl std::fmt::Debug for RgbImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RgbImage({}x{})", self.width, self.height)
    }
}

impl RgbImage {
    /// The image as PNG bytes.
    pub fn to_png(&self) -> Vec<u8> {
        let mut bytes = Vec::new();
        let mut encoder = png::Encoder::new(&mut bytes, self.width as u32, self.height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        // Writing into a Vec cannot fail, and the pixel count always matches the header.
        if let Ok(mut writer) = encoder.write_header() {
            let _ = writer.write_image_data(&self.pixels);
        }
        bytes
    }

    /// Writes the image as a PNG file, atomically (a temporary file, then a rename).
    pub fn save_png(&self, path: &Path) -> Result<(), SimError> {
        scenarios::write_atomically(path, &self.to_png())
            .map_err(|source| SimError::Write { path: path.to_owned(), source })
    }

    /// The image enlarged `factor` times by repeating pixels, for people to look at.
    pub fn upscale(&self, factor: usize) -> RgbImage {
        let (width, height) = (self.width * factor, self.height * factor);
        let mut pixels = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            for x in 0..width {
                let src = ((y / factor) * self.width + x / factor) * 3;
                pixels.extend_from_slice(&self.pixels[src..src + 3]);
            }
        }
        RgbImage { width, height, pixels }
    }

    /// The images side by side, left to right, on a white background where heights differ.
    pub fn hstack(images: &[RgbImage]) -> RgbImage {
        let width = images.iter().map(|i| i.width).sum();
        let height = images.iter().map(|i| i.height).max().unwrap_or(0);
        let mut pixels = vec![255; width * height * 3];
        let mut x0 = 0;
        for image in images {
            for row in 0..image.height {
                let src = &image.pixels[row * image.width * 3..(row + 1) * image.width * 3];
                let start = (row * width + x0) * 3;
                pixels[start..start + src.len()].copy_from_slice(src);
            }
            x0 += image.width;
        }
        RgbImage { width, height, pixels }
    }

    /// The images one above the other, on a white background where widths differ.
    pub fn vstack(images: &[RgbImage]) -> RgbImage {
        let width = images.iter().map(|i| i.width).max().unwrap_or(0);
        let height = images.iter().map(|i| i.height).sum();
        let mut pixels = vec![255; width * height * 3];
        let mut y0 = 0;
        for image in images {
            for row in 0..image.height {
                let src = &image.pixels[row * image.width * 3..(row + 1) * image.width * 3];
                let start = (y0 + row) * width * 3;
                pixels[start..start + src.len()].copy_from_slice(src);
            }
            y0 += image.height;
        }
        RgbImage { width, height, pixels }
    }

    /// Number of pixels that differ from `other` by more than `threshold` in any channel.
    pub fn pixels_differing_from(&self, other: &RgbImage, threshold: u8) -> usize {
        self.pixels
            .chunks_exact(3)
            .zip(other.pixels.chunks_exact(3))
            .filter(|(a, b)| a.iter().zip(b.iter()).any(|(x, y)| x.abs_diff(*y) > threshold))
            .count()
    }
}
