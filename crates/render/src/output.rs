//! PNG frames and animated PNGs (APNG), written through `lf_data::atomic`: a file exists
//! only once complete, and a failed run leaves none.

use std::cell::RefCell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use lf_data::atomic::AtomicFile;

use crate::{Image, RenderError, invalid};

fn png_error(path: &Path, e: impl std::fmt::Display) -> RenderError {
    RenderError::Png {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

fn encoder<W: Write>(w: W, image_size: (u32, u32)) -> png::Encoder<'static, W> {
    let mut e = png::Encoder::new(w, image_size.0, image_size.1);
    e.set_color(png::ColorType::Rgba);
    e.set_depth(png::BitDepth::Eight);
    e.set_compression(png::Compression::Fast);
    e
}

/// `image` as PNG bytes (8-bit RGBA).
pub fn encode_png(image: &Image) -> Result<Vec<u8>, RenderError> {
    let mut out = Vec::new();
    let path = Path::new("<memory>");
    let mut w = encoder(&mut out, (image.width, image.height))
        .write_header()
        .map_err(|e| png_error(path, e))?;
    w.write_image_data(&image.rgba)
        .map_err(|e| png_error(path, e))?;
    w.finish().map_err(|e| png_error(path, e))?;
    Ok(out)
}

/// Writes `image` to `path` as PNG, atomically.
pub fn write_png(path: impl AsRef<Path>, image: &Image) -> Result<(), RenderError> {
    let path = path.as_ref();
    let bytes = encode_png(image).map_err(|e| match e {
        RenderError::Png { message, .. } => png_error(path, message),
        e => e,
    })?;
    Ok(lf_data::atomic::write(path, &bytes)?)
}

/// The atomic file, shared between the PNG writer (which owns its sink) and
/// [`ApngWriter::finish`] (which commits it).
#[derive(Clone)]
struct Sink(Rc<RefCell<AtomicFile>>);

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.0.borrow_mut().flush()
    }
}

/// An animated PNG streamed to disk frame by frame: every frame the same size, shown for
/// `delay_s` seconds, looping forever. The file appears at its path on
/// [`ApngWriter::finish`] after exactly the frames announced; dropped before that, it
/// leaves nothing.
pub struct ApngWriter {
    path: PathBuf,
    file: Rc<RefCell<AtomicFile>>,
    writer: Option<png::Writer<Sink>>,
    size: (u32, u32),
    frames: u32,
    written: u32,
}

impl ApngWriter {
    /// Starts `path` for `frames` frames of `width`×`height`, each shown `delay_s` seconds
    /// (rounded to milliseconds, at least one).
    pub fn create(
        path: impl AsRef<Path>,
        (width, height): (u32, u32),
        frames: u32,
        delay_s: f64,
    ) -> Result<Self, RenderError> {
        let path = path.as_ref().to_owned();
        if frames == 0 {
            return Err(invalid(
                path.display().to_string(),
                "an animation needs at least one frame",
            ));
        }
        let file = Rc::new(RefCell::new(AtomicFile::create(&path)?));
        let mut e = encoder(Sink(file.clone()), (width, height));
        let ms = (delay_s * 1000.0).round().clamp(1.0, u16::MAX as f64) as u16;
        e.set_animated(frames, 0).map_err(|e| png_error(&path, e))?;
        e.set_frame_delay(ms, 1000)
            .map_err(|e| png_error(&path, e))?;
        let writer = e.write_header().map_err(|e| png_error(&path, e))?;
        Ok(Self {
            path,
            file,
            writer: Some(writer),
            size: (width, height),
            frames,
            written: 0,
        })
    }

    /// Appends the next frame.
    pub fn push(&mut self, image: &Image) -> Result<(), RenderError> {
        if (image.width, image.height) != self.size {
            return Err(png_error(
                &self.path,
                format!(
                    "frame {} is {}×{}, the animation {}×{}",
                    self.written, image.width, image.height, self.size.0, self.size.1
                ),
            ));
        }
        if self.written == self.frames {
            return Err(png_error(
                &self.path,
                format!("more than the {} frames announced", self.frames),
            ));
        }
        let w = self.writer.as_mut().expect("present until finish");
        w.write_image_data(&image.rgba)
            .map_err(|e| png_error(&self.path, e))?;
        self.written += 1;
        Ok(())
    }

    /// Ends the file and renames it into place.
    pub fn finish(mut self) -> Result<(), RenderError> {
        if self.written != self.frames {
            return Err(png_error(
                &self.path,
                format!("{} frames of the {} announced", self.written, self.frames),
            ));
        }
        let w = self.writer.take().expect("present until finish");
        w.finish().map_err(|e| png_error(&self.path, e))?;
        let file = Rc::try_unwrap(self.file)
            .unwrap_or_else(|_| unreachable!("the writer, the only other owner, is gone"))
            .into_inner();
        Ok(file.commit()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: u32, h: u32, seed: u8) -> Image {
        let rgba = (0..4 * w * h)
            .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed))
            .collect();
        Image {
            width: w,
            height: h,
            rgba,
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("lf-render-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A PNG and an APNG decode (by the `png` crate's decoder) to exactly the pixels and
    /// frames written, with the delay asked for.
    #[test]
    fn png_and_apng_round_trip() {
        let dir = scratch("png");
        let a = image(13, 7, 0);
        write_png(dir.join("a.png"), &a).unwrap();
        let mut r = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(dir.join("a.png")).unwrap(),
        ))
        .read_info()
        .unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (13, 7));
        assert_eq!(buf, a.rgba);

        let frames = [image(13, 7, 1), image(13, 7, 2), image(13, 7, 3)];
        let mut anim = ApngWriter::create(dir.join("anim.png"), (13, 7), 3, 0.04).unwrap();
        for f in &frames {
            anim.push(f).unwrap();
        }
        assert!(!dir.join("anim.png").exists(), "nothing before finish");
        anim.finish().unwrap();
        let mut r = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(dir.join("anim.png")).unwrap(),
        ))
        .read_info()
        .unwrap();
        let actl = r.info().animation_control.unwrap();
        assert_eq!((actl.num_frames, actl.num_plays), (3, 0));
        for f in &frames {
            r.next_frame(&mut buf).unwrap();
            let fctl = r.info().frame_control.unwrap();
            assert_eq!((fctl.delay_num, fctl.delay_den), (40, 1000));
            assert_eq!(buf, f.rgba);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Short of its frames, a wrong-sized frame or dropped, an animation leaves no file.
    #[test]
    fn unfinished_animation_leaves_nothing() {
        let dir = scratch("apng-fail");
        let path = dir.join("anim.png");
        let mut anim = ApngWriter::create(&path, (4, 4), 2, 0.02).unwrap();
        anim.push(&image(4, 4, 0)).unwrap();
        let err = anim.push(&image(5, 4, 0)).unwrap_err().to_string();
        assert!(err.contains("anim.png") && err.contains("5×4"), "{err}");
        let err = anim.finish().unwrap_err().to_string();
        assert!(err.contains("1 frames of the 2"), "{err}");
        let anim = ApngWriter::create(&path, (4, 4), 2, 0.02).unwrap();
        drop(anim);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
