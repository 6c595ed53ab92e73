//! The frames of a coded capture, summed page by page: what the detection on
//! difference images works on, and what the capture folder keeps (the sums are
//! exact, so a saved capture detects as it did). Pure data, no I/O.

use image::{ImageBuffer, RgbImage};

use super::coded::{PageRole, Plan};
use super::frame::DepthImage;
use super::plane::Plane;
use crate::geometry::Intrinsics;
use protocol::tablet::Draw;

/// Most frames one page may sum (each channel's sum is a `u16`).
pub const MAX_FRAMES_PER_PAGE: u32 = 257;

/// The frames of one page, summed.
#[derive(Debug, Clone, PartialEq)]
pub struct PageFrames {
    /// What the page is for.
    pub role: PageRole,
    /// What the tablet drew.
    pub draw: Draw,
    /// How many frames are summed.
    pub frames: u32,
    /// Per pixel and channel (RGB interleaved), the sum of the frames' values.
    pub sum: Vec<u16>,
}

/// Why a frame or a saved page does not fit the capture.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PagesError {
    /// Another size than the capture's.
    #[error("a {got:?} frame in a capture of {want:?} px")]
    Size {
        /// The frame's width and height.
        got: (u32, u32),
        /// The capture's.
        want: (u32, u32),
    },
    /// A page index past the plan.
    #[error("page {0} is not in the capture's plan")]
    NoPage(usize),
    /// Too many frames on one page.
    #[error("page {0} already sums {MAX_FRAMES_PER_PAGE} frames")]
    Full(usize),
}

/// A coded capture's pages: one sum of frames each, and the depth of every
/// frame averaged.
#[derive(Debug, Clone, PartialEq)]
pub struct Pages {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// The colour stream's intrinsics.
    pub intrinsics: Intrinsics,
    /// Millimetres per depth unit.
    pub depth_scale_mm: f64,
    /// The pages, in the order shown.
    pub pages: Vec<PageFrames>,
    depth_sum: Vec<u32>,
    depth_count: Vec<u16>,
}

impl Pages {
    /// Empty pages for `plan`, for frames of this camera.
    pub fn new(plan: &Plan, intrinsics: Intrinsics, depth_scale_mm: f64) -> Self {
        let n = (intrinsics.width * intrinsics.height) as usize;
        Self {
            width: intrinsics.width,
            height: intrinsics.height,
            intrinsics,
            depth_scale_mm,
            pages: plan
                .pages
                .iter()
                .map(|p| PageFrames {
                    role: p.role,
                    draw: p.draw.clone(),
                    frames: 0,
                    sum: vec![0; 3 * n],
                })
                .collect(),
            depth_sum: vec![0; n],
            depth_count: vec![0; n],
        }
    }

    /// Pages read back from their sums and the averaged depth (a saved
    /// capture).
    ///
    /// # Errors
    /// [`PagesError::Size`] when a sum or the depth is not the camera's size.
    pub fn from_parts(
        intrinsics: Intrinsics,
        depth_scale_mm: f64,
        pages: Vec<PageFrames>,
        depth: &DepthImage,
    ) -> Result<Self, PagesError> {
        let want = (intrinsics.width, intrinsics.height);
        let n = (want.0 * want.1) as usize;
        if depth.dimensions() != want {
            return Err(PagesError::Size {
                got: depth.dimensions(),
                want,
            });
        }
        if let Some(p) = pages.iter().find(|p| p.sum.len() != 3 * n) {
            let got = (p.sum.len() / 3) as u32;
            return Err(PagesError::Size {
                got: (got / want.1.max(1), want.1),
                want,
            });
        }
        let depth_sum: Vec<u32> = depth.as_raw().iter().map(|&d| u32::from(d)).collect();
        let depth_count = depth.as_raw().iter().map(|&d| u16::from(d != 0)).collect();
        Ok(Self {
            width: want.0,
            height: want.1,
            intrinsics,
            depth_scale_mm,
            pages,
            depth_sum,
            depth_count,
        })
    }

    /// Adds a frame (colour and the depth aligned to it) to page `page`.
    ///
    /// # Errors
    /// [`PagesError`] when the frame is of another size, the page does not
    /// exist or is full.
    pub fn add(
        &mut self,
        page: usize,
        colour: &RgbImage,
        depth: &DepthImage,
    ) -> Result<(), PagesError> {
        let want = (self.width, self.height);
        for got in [colour.dimensions(), depth.dimensions()] {
            if got != want {
                return Err(PagesError::Size { got, want });
            }
        }
        let p = self.pages.get_mut(page).ok_or(PagesError::NoPage(page))?;
        if p.frames >= MAX_FRAMES_PER_PAGE {
            return Err(PagesError::Full(page));
        }
        p.frames += 1;
        for (s, &c) in p.sum.iter_mut().zip(colour.as_raw()) {
            *s += u16::from(c);
        }
        for ((s, n), &d) in self
            .depth_sum
            .iter_mut()
            .zip(&mut self.depth_count)
            .zip(depth.as_raw())
        {
            if d != 0 {
                *s += u32::from(d);
                *n += 1;
            }
        }
        Ok(())
    }

    /// Frames summed on page `page`.
    pub fn frames(&self, page: usize) -> u32 {
        self.pages[page].frames
    }

    /// The mean equal-weight grey of page `page` (zeros without frames).
    pub fn grey(&self, page: usize) -> Plane {
        let p = &self.pages[page];
        let scale = 1.0 / (3.0 * p.frames.max(1) as f32);
        Plane {
            width: self.width as usize,
            height: self.height as usize,
            data: p
                .sum
                .chunks_exact(3)
                .map(|c| (f32::from(c[0]) + f32::from(c[1]) + f32::from(c[2])) * scale)
                .collect(),
        }
    }

    /// The mean grey of several pages, each weighted by its frames.
    pub fn grey_of(&self, pages: &[usize]) -> Plane {
        let frames: u32 = pages.iter().map(|&p| self.pages[p].frames).sum();
        let scale = 1.0 / (3.0 * frames.max(1) as f32);
        let mut data = vec![0f32; (self.width * self.height) as usize];
        for &p in pages {
            for (d, c) in data.iter_mut().zip(self.pages[p].sum.chunks_exact(3)) {
                *d += f32::from(c[0]) + f32::from(c[1]) + f32::from(c[2]);
            }
        }
        for d in &mut data {
            *d *= scale;
        }
        Plane {
            width: self.width as usize,
            height: self.height as usize,
            data,
        }
    }

    /// [`Pages::grey_of`] on the `w × h` patch whose top-left pixel is
    /// (`x0`, `y0`) only (it must lie inside the image).
    pub fn grey_patch(
        &self,
        pages: &[usize],
        (x0, y0): (usize, usize),
        (w, h): (usize, usize),
    ) -> Plane {
        let frames: u32 = pages.iter().map(|&p| self.pages[p].frames).sum();
        let scale = 1.0 / (3.0 * frames.max(1) as f32);
        let width = self.width as usize;
        let mut data = vec![0f32; w * h];
        for &p in pages {
            let sum = &self.pages[p].sum;
            for y in 0..h {
                let row = 3 * ((y0 + y) * width + x0);
                for (x, d) in data[y * w..(y + 1) * w].iter_mut().enumerate() {
                    let c = &sum[row + 3 * x..row + 3 * x + 3];
                    *d += f32::from(c[0]) + f32::from(c[1]) + f32::from(c[2]);
                }
            }
        }
        for d in &mut data {
            *d *= scale;
        }
        Plane {
            width: w,
            height: h,
            data,
        }
    }

    /// The mean colour of page `page`, rounded to 8 bits.
    pub fn colour(&self, page: usize) -> RgbImage {
        let p = &self.pages[page];
        let n = f32::from(u16::try_from(p.frames.max(1)).unwrap_or(u16::MAX));
        RgbImage::from_raw(
            self.width,
            self.height,
            p.sum
                .iter()
                .map(|&s| (f32::from(s) / n).round().min(255.0) as u8)
                .collect(),
        )
        .expect("three sums per pixel")
    }

    /// The depth averaged over every frame's valid pixels (0 where no frame
    /// had one).
    pub fn depth(&self) -> DepthImage {
        ImageBuffer::from_raw(
            self.width,
            self.height,
            self.depth_sum
                .iter()
                .zip(&self.depth_count)
                .map(|(&s, &n)| {
                    if n == 0 {
                        0
                    } else {
                        (f64::from(s) / f64::from(n)).round().clamp(1.0, 65535.0) as u16
                    }
                })
                .collect(),
        )
        .expect("one depth per pixel")
    }

    /// The indices of the pages with this role.
    pub fn with_role(&self, role: PageRole) -> Vec<usize> {
        (0..self.pages.len())
            .filter(|&p| self.pages[p].role == role)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::layout::Layout;

    #[test]
    fn sums_average_to_the_frames_mean_and_depth_skips_dropouts() {
        let plan = Plan::for_layout(&Layout::paper());
        let intr = Intrinsics {
            width: 4,
            height: 2,
            ..Intrinsics::PAPER_SR300
        };
        let mut pages = Pages::new(&plan, intr, 0.125);
        let a = RgbImage::from_pixel(4, 2, image::Rgb([10, 20, 30]));
        let b = RgbImage::from_pixel(4, 2, image::Rgb([11, 20, 30]));
        let mut d1: DepthImage = ImageBuffer::from_pixel(4, 2, image::Luma([1000]));
        d1.put_pixel(0, 0, image::Luma([0]));
        let d2: DepthImage = ImageBuffer::from_pixel(4, 2, image::Luma([1002]));
        pages.add(1, &a, &d1).unwrap();
        pages.add(1, &b, &d2).unwrap();
        assert_eq!(pages.frames(1), 2);
        assert!((pages.grey(1).data[0] - (10.5 + 20.0 + 30.0) / 3.0).abs() < 1e-5);
        let depth = pages.depth();
        assert_eq!(depth.get_pixel(0, 0).0[0], 1002);
        assert_eq!(depth.get_pixel(1, 0).0[0], 1001);
        assert_eq!(
            pages.add(1, &RgbImage::new(3, 2), &d2),
            Err(PagesError::Size {
                got: (3, 2),
                want: (4, 2)
            })
        );
        assert_eq!(pages.add(99, &a, &d2), Err(PagesError::NoPage(99)));
        assert_eq!(pages.with_role(PageRole::Blank), vec![0, 7]);
    }
}
