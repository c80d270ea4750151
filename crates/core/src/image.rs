//! PNG files, read and written as wayguard uses them everywhere: 8-bit RGB and grey, 16-bit
//! grey (Cityscapes instance ids), written atomically (a `.partial` file and a rename), and
//! read only after the header's size has been checked against [`MAX_IMAGE_SIDE`].

use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    // The OS error is part of the message and not a `source`: a source would print it a
    // second time in an error chain.
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: not a readable PNG: {message}")]
    Png { path: String, message: String },
    #[error(
        "{path}: a {width}x{height} px image is over the limit of {max} px a side; it is not decoded"
    )]
    TooLarge {
        path: String,
        width: u32,
        height: u32,
        max: u32,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ImageError + '_ {
    move |cause| ImageError::Io {
        path: path.display().to_string(),
        cause,
    }
}

/// The largest image side, in pixels, that wayguard decodes or draws. An image file's header
/// is read first and a larger image refused before its pixels are allocated: a compressed
/// file of 1 MB can declare 20000x20000 px and take gigabytes to decode. The largest images
/// wayguard reads (Mapillary Vistas, up to about 5000 px wide) fit with room to spare; at
/// the limit an RGBA image takes 256 MB.
pub const MAX_IMAGE_SIDE: u32 = 8000;

/// Refuses an image whose header declares a side over [`MAX_IMAGE_SIDE`].
pub fn check_image_size(path: &Path, width: u32, height: u32) -> Result<(), ImageError> {
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(ImageError::TooLarge {
            path: path.display().to_string(),
            width,
            height,
            max: MAX_IMAGE_SIDE,
        });
    }
    Ok(())
}

/// A decoded PNG: 8-bit samples in `data8` or 16-bit in `data16`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data8: Vec<u8>,
    pub data16: Vec<u16>,
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), ImageError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    // Write to a temporary name and rename, so an interrupted run never leaves a torn file.
    // Errors name `path`, the file the caller asked for, and a failed write removes the
    // temporary.
    let tmp = path.with_extension("png.partial");
    let written = (|| {
        let file = std::fs::File::create(&tmp).map_err(io_err(path))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
        enc.set_color(color);
        enc.set_depth(depth);
        enc.set_compression(png::Compression::Fast);
        let png_err = |e: png::EncodingError| ImageError::Png {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let mut w = enc.write_header().map_err(png_err)?;
        w.write_image_data(data).map_err(png_err)?;
        w.finish().map_err(png_err)?;
        std::fs::rename(&tmp, path).map_err(io_err(path))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

pub fn write_rgb(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), ImageError> {
    write_png(
        path,
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        rgb,
    )
}

pub fn write_gray8(path: &Path, width: usize, height: usize, v: &[u8]) -> Result<(), ImageError> {
    write_png(
        path,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        v,
    )
}

pub fn write_gray16(path: &Path, width: usize, height: usize, v: &[u16]) -> Result<(), ImageError> {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_be_bytes()).collect();
    write_png(
        path,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &bytes,
    )
}

pub fn read_png(path: &Path) -> Result<Image, ImageError> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let png_err = |e: png::DecodingError| ImageError::Png {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec.read_info().map_err(png_err)?;
    let header = reader.info();
    check_image_size(path, header.width, header.height)?;
    let mut buf = vec![
        0;
        reader.output_buffer_size().ok_or_else(|| ImageError::Png {
            path: path.display().to_string(),
            message: "image too large".into()
        })?
    ];
    let info = reader.next_frame(&mut buf).map_err(png_err)?;
    buf.truncate(info.buffer_size());
    let channels = info.color_type.samples();
    let (width, height) = (info.width as usize, info.height as usize);
    Ok(match info.bit_depth {
        png::BitDepth::Sixteen => Image {
            width,
            height,
            channels,
            data8: Vec::new(),
            data16: buf
                .chunks_exact(2)
                .map(|b| u16::from_be_bytes([b[0], b[1]]))
                .collect(),
        },
        _ => Image {
            width,
            height,
            channels,
            data8: buf,
            data16: Vec::new(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_over_the_size_limit_is_refused_from_its_header() {
        let root = std::env::temp_dir().join(format!("wayguard-image-huge-{}", std::process::id()));
        std::fs::create_dir_all(&root).unwrap();
        // A valid header for 20000x20000 px and a token of pixel data: decoding it would need
        // 1.2 GB.
        let path = root.join("huge.png");
        let file = std::fs::File::create(&path).unwrap();
        let mut enc = png::Encoder::new(file, 20_000, 20_000);
        enc.set_color(png::ColorType::Rgb);
        let mut w = enc.write_header().unwrap();
        w.write_chunk(png::chunk::IDAT, &[0; 16]).unwrap();
        drop(w);
        let e = read_png(&path).unwrap_err().to_string();
        assert!(e.contains("huge.png") && e.contains("20000x20000"), "{e}");
        assert!(e.contains(&format!("limit of {MAX_IMAGE_SIDE} px")), "{e}");
        let _ = std::fs::remove_dir_all(&root);
    }
}
