//! Textured and vertex-coloured opaque surfaces as the tracer shades them: each mesh's images
//! as a mip pyramid (2 x 2 box filter, in linear space for sRGB colour), looked up trilinearly
//! at the level the ray's footprint covers, through the mesh's own materials (base colour
//! factor x texture x `COLOR_0`, alpha with its mode: `crate::mesh::Material::at`).

use crate::mesh::texture::Image;
use crate::mesh::{Material as MeshMaterial, Mesh, NONE};
use glam::Vec2;

/// One mesh's images at every level: `levels[0]` the images as decoded, each next level half
/// the size (rounded up, down to 1 x 1; a smaller image stays at 1 x 1).
#[derive(Debug, Clone, Default)]
pub struct Pyramid {
    levels: Vec<Vec<Image>>,
}

impl Pyramid {
    /// The pyramid of `images`; `srgb[i]` says whether image `i`'s colour channels are sRGB
    /// (averaged in linear space and encoded back), alpha is averaged as it is.
    pub fn build(images: Vec<Image>, srgb: &[bool]) -> Pyramid {
        let mut levels = vec![images];
        loop {
            let last = &levels[levels.len() - 1];
            if last.iter().all(|i| i.width == 1 && i.height == 1) {
                break;
            }
            let next = last
                .iter()
                .enumerate()
                .map(|(k, i)| half(i, srgb.get(k).copied().unwrap_or(true)))
                .collect();
            levels.push(next);
        }
        Pyramid { levels }
    }

    /// Colour and coverage of `m` at `uv` with vertex colour `vertex`, read at the fractional
    /// pyramid `level` (trilinear: the two levels around it, blended; clamped to the pyramid).
    pub fn at(
        &self,
        m: &MeshMaterial,
        uv: Option<Vec2>,
        vertex: [f32; 4],
        level: f32,
    ) -> ([f32; 3], f32) {
        let top = self.levels.len().saturating_sub(1);
        if top == 0 || level.is_nan() || level <= 0.0 {
            return m.at(self.levels.first().map_or(&[], |l| l), uv, vertex);
        }
        let l = level.min(top as f32);
        let l0 = l.floor() as usize;
        let f = l - l0 as f32;
        let (c0, a0) = m.at(&self.levels[l0], uv, vertex);
        if f == 0.0 || l0 == top {
            return (c0, a0);
        }
        let (c1, a1) = m.at(&self.levels[l0 + 1], uv, vertex);
        let mix = |a: f32, b: f32| a + (b - a) * f;
        (
            [mix(c0[0], c1[0]), mix(c0[1], c1[1]), mix(c0[2], c1[2])],
            mix(a0, a1),
        )
    }

    /// The pyramid of `mesh`'s images: sRGB where a material reads one as an sRGB base colour
    /// map, linear where only data (alpha) maps read it.
    pub fn of_mesh(mesh: &Mesh) -> Pyramid {
        let mut srgb = vec![false; mesh.images.len()];
        for m in &mesh.materials {
            if let Some(t) = m.color_texture {
                srgb[t.image as usize] |= t.srgb;
            }
        }
        Pyramid::build(mesh.images.clone(), &srgb)
    }

    /// The levels held.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }
}

/// `image` at half its size: each texel the mean of the (up to) 2 x 2 it covers.
fn half(image: &Image, srgb: bool) -> Image {
    let (w, h) = (
        image.width.div_ceil(2).max(1),
        image.height.div_ceil(2).max(1),
    );
    let decode = |c: u8| {
        if srgb {
            super::image::srgb_to_linear(c as f32 / 255.0)
        } else {
            c as f32 / 255.0
        }
    };
    let encode = |x: f32| {
        let v = if srgb {
            super::image::linear_to_srgb(x)
        } else {
            x
        };
        (v * 255.0).round().clamp(0.0, 255.0) as u8
    };
    let mut texels = Vec::with_capacity(w as usize * h as usize);
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0.0f32; 4];
            let mut n = 0.0;
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (sx, sy) = (2 * x + dx, 2 * y + dy);
                if sx >= image.width || sy >= image.height {
                    continue;
                }
                let p = image.texels[(sy * image.width + sx) as usize];
                for k in 0..3 {
                    sum[k] += decode(p[k]);
                }
                sum[3] += p[3] as f32 / 255.0;
                n += 1.0;
            }
            let alpha = ((sum[3] / n) * 255.0).round().clamp(0.0, 255.0) as u8;
            texels.push([
                encode(sum[0] / n),
                encode(sum[1] / n),
                encode(sum[2] / n),
                alpha,
            ]);
        }
    }
    let opaque = texels.iter().all(|p| p[3] == 255);
    Image {
        width: w,
        height: h,
        texels,
        opaque,
    }
}

/// What a textured or vertex-coloured triangle carries for shading: its corners' UVs and
/// colours, and `log2` of its texture's texels per world unit at level 0 (so the level a
/// footprint of diameter `D` covers is `log2 D + lod`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangleLook {
    pub uv: Option<[Vec2; 3]>,
    pub color: [[f32; 4]; 3],
    pub lod: f32,
}

impl TriangleLook {
    /// The look of the triangle of `mesh` with corners `corners` (indices into
    /// `mesh.corners`), of material `m`.
    pub fn of(mesh: &Mesh, corners: [usize; 3], m: &MeshMaterial) -> TriangleLook {
        let cs = corners.map(|c| mesh.corners[c]);
        let uv = cs
            .iter()
            .all(|c| c.uv != NONE)
            .then(|| cs.map(|c| mesh.uvs[c.uv as usize]));
        let color = cs.map(|c| {
            if c.color != NONE {
                mesh.colors[c.color as usize]
            } else {
                [1.0; 4]
            }
        });
        let texture = m.color_texture.or(m.alpha_texture);
        let lod = match (uv, texture) {
            (Some(uv), Some(t)) => {
                let p = cs.map(|c| mesh.positions[c.position as usize].as_dvec3());
                let world = (p[1] - p[0]).cross(p[2] - p[0]).length();
                let uv = uv.map(|x| x.as_dvec2());
                let uv_area = (uv[1] - uv[0]).perp_dot(uv[2] - uv[0]).abs();
                texel_lod(uv_area, world, &mesh.images[t.image as usize])
            }
            _ => 0.0,
        };
        TriangleLook { uv, color, lod }
    }

    /// The UV and vertex colour at barycentric `(b1, b2)`.
    pub fn at(&self, b1: f64, b2: f64) -> (Option<Vec2>, [f32; 4]) {
        let (b1, b2) = (b1 as f32, b2 as f32);
        let b0 = 1.0 - b1 - b2;
        let uv = self.uv.map(|u| u[0] * b0 + u[1] * b1 + u[2] * b2);
        let c = std::array::from_fn(|k| {
            self.color[0][k] * b0 + self.color[1][k] * b1 + self.color[2][k] * b2
        });
        (uv, c)
    }
}

/// `log2` of the texels per world unit of `image` over a surface of `world` area whose UVs
/// cover `uv_area` (0 for a degenerate surface or UV map).
pub fn texel_lod(uv_area: f64, world: f64, image: &Image) -> f32 {
    let texels = uv_area * image.width as f64 * image.height as f64;
    if world > 0.0 && texels > 0.0 {
        (0.5 * (texels / world).log2()) as f32
    } else {
        0.0
    }
}

/// Whether a mesh material needs a look to render as the file says: a texture, vertex colours
/// on the mesh, or an alpha mode that is not opaque.
pub fn needs_look(mesh: &Mesh, m: &MeshMaterial) -> bool {
    m.varies() || !mesh.colors.is_empty() || m.alpha_mode != crate::mesh::AlphaMode::Opaque
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(width: u32, height: u32, f: impl Fn(u32, u32) -> [u8; 4]) -> Image {
        let texels: Vec<[u8; 4]> = (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .map(|(x, y)| f(x, y))
            .collect();
        let opaque = texels.iter().all(|p| p[3] == 255);
        Image {
            width,
            height,
            texels,
            opaque,
        }
    }

    #[test]
    fn every_level_keeps_the_mean_in_linear_space() {
        // A checker of sRGB 0 and 255 averages to linear 0.5 (not sRGB 128), at every level.
        let checker = image(16, 8, |x, y| {
            let v = if (x + y) % 2 == 0 { 255 } else { 0 };
            [v, v, v, 255]
        });
        let p = Pyramid::build(vec![checker], &[true]);
        assert_eq!(p.levels(), 5, "16 x 8, 8 x 4, 4 x 2, 2 x 1, 1 x 1");
        for level in &p.levels[1..] {
            for t in &level[0].texels {
                let linear = crate::render::image::srgb_to_linear(t[0] as f32 / 255.0);
                assert!((linear - 0.5).abs() < 0.003, "{t:?}");
            }
        }
        // Odd sizes: the last column averages the texels it has.
        let odd = image(3, 1, |x, _| {
            [[0, 0, 0, 0], [0, 0, 0, 255], [0, 0, 0, 51]][x as usize]
        });
        let p = Pyramid::build(vec![odd], &[false]);
        assert_eq!(
            p.levels[1][0].texels,
            [[0, 0, 0, 128], [0, 0, 0, 51]],
            "(0 + 255) / 2 rounded, and 51 alone"
        );
    }

    #[test]
    fn a_look_interpolates_uv_and_colour_and_knows_its_texel_density() {
        let mut mesh = Mesh::from_polygons(
            vec![
                glam::Vec3::ZERO,
                glam::Vec3::new(2.0, 0.0, 0.0),
                glam::Vec3::new(0.0, 2.0, 0.0),
            ],
            &[vec![0, 1, 2]],
        );
        mesh.uvs = vec![Vec2::ZERO, Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0)];
        for (k, c) in mesh.corners.iter_mut().enumerate() {
            c.uv = k as u32;
        }
        mesh.images.push(image(64, 64, |_, _| [255; 4]));
        let mut m = crate::mesh::default_material();
        m.color_texture = Some(crate::mesh::texture::Texture::of(0));
        let look = TriangleLook::of(&mesh, [0, 1, 2], &m);
        // 64 texels across 2 world units: 32 a unit, log2 32 = 5.
        assert!((look.lod - 5.0).abs() < 1e-6, "{}", look.lod);
        let (uv, c) = look.at(0.25, 0.5);
        assert_eq!(uv, Some(Vec2::new(0.25, 0.5)));
        assert_eq!(c, [1.0; 4]);
    }
}
