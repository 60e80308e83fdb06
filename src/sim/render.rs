//! Anti-aliased rendering of a task's shapes into RGB u8 frames with tiny-skia.
//!
//! World coordinates are mapped onto the square frame: `extent` world units span `size` pixels,
//! x to the right and y downwards (as in PushT's pygame view), so one scene renders at 32, 64 or
//! 96 pixels without change.

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Transform};

/// An RGB colour.
pub type Rgb = [u8; 3];

pub struct Canvas {
    pixmap: Pixmap,
    scale: f32,
}

impl Canvas {
    /// A canvas of `size` x `size` pixels showing world coordinates `0..extent`.
    pub fn new(size: u32, extent: f32) -> Canvas {
        let pixmap = Pixmap::new(size.max(1), size.max(1)).expect("a non-empty pixmap");
        Canvas {
            pixmap,
            scale: size as f32 / extent,
        }
    }

    pub fn clear(&mut self, colour: Rgb) {
        self.pixmap
            .fill(Color::from_rgba8(colour[0], colour[1], colour[2], 255));
    }

    fn paint(colour: Rgb) -> Paint<'static> {
        let mut paint = Paint::default();
        paint.set_color_rgba8(colour[0], colour[1], colour[2], 255);
        paint.anti_alias = true;
        paint
    }

    fn fill(&mut self, path: Option<tiny_skia::Path>, colour: Rgb) {
        if let Some(path) = path {
            self.pixmap.fill_path(
                &path,
                &Self::paint(colour),
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }

    pub fn circle(&mut self, centre: [f32; 2], radius: f32, colour: Rgb) {
        let s = self.scale;
        let path = PathBuilder::from_circle(centre[0] * s, centre[1] * s, radius * s);
        self.fill(path, colour);
    }

    /// A filled polygon given by its corners in world coordinates.
    pub fn polygon(&mut self, corners: &[[f32; 2]], colour: Rgb) {
        // Scaled here rather than by a path transform: the two rasterise a little differently,
        // and datasets should not change with a refactor.
        let s = self.scale;
        let mut pb = PathBuilder::new();
        for (i, p) in corners.iter().enumerate() {
            if i == 0 {
                pb.move_to(p[0] * s, p[1] * s);
            } else {
                pb.line_to(p[0] * s, p[1] * s);
            }
        }
        pb.close();
        self.fill(pb.finish(), colour);
    }

    /// Writes the frame as packed RGB (the pixmap is opaque, so premultiplication is a no-op).
    pub fn write_rgb(&self, out: &mut Vec<u8>) {
        out.clear();
        out.reserve(self.pixmap.data().len() / 4 * 3);
        for px in self.pixmap.data().chunks_exact(4) {
            out.extend_from_slice(&px[..3]);
        }
    }
}
