//! Meshes out of a trained field: density sampled on a lattice over the
//! scene box on the device (`glsl/density_grid.comp` positions, then the
//! field's density network), the isosurface at a density threshold
//! ([`crate::geometry::marching`]), vertex colours from the field's colour
//! network looking at each vertex head-on (direction = minus its normal).

use glam::Vec3;

use crate::data::Aabb;
use crate::error::{Error, Result};
use crate::geometry::marching::{isosurface, Mesh, ScalarGrid};
use crate::kernels::density_grid::{DensityGrid, GridPlacement};
use crate::nerf::field::{Appearance, Field};
use crate::vk::Context;

/// Points per axis for a lattice over `aabb` whose longest side gets
/// `resolution` points (the others proportionally fewer, at least 2), so the
/// spacing is (nearly) the same on every axis.
pub fn lattice_resolution(aabb: &Aabb, resolution: u32) -> [u32; 3] {
    let size = aabb.size();
    let longest = size.max_element().max(f32::MIN_POSITIVE);
    size.to_array().map(|s| {
        let r = ((resolution.max(2) - 1) as f32 * s / longest).round() as u32 + 1;
        r.clamp(2, resolution.max(2))
    })
}

/// Evaluates the field's density (activated sigma, per world unit) at the
/// points of a `res` lattice spanning `aabb` corner to corner, in chunks of
/// the field's scratch capacity.
pub fn sample_density(
    ctx: &Context,
    field: &Field,
    aabb: &Aabb,
    res: [u32; 3],
) -> Result<ScalarGrid> {
    let grid = DensityGrid::placed(ctx, res, placement(field))?;
    let total = grid.points();
    let chunk = field.scratch.capacity.clamp(1, 1 << 20);
    let positions = ctx.create_buffer("density grid positions", 12 * chunk as u64)?;
    let mut values = Vec::with_capacity(total as usize);
    let mut first = 0;
    while first < total {
        let n = chunk.min(total - first);
        let mut rec = ctx.recorder();
        grid.record(&mut rec, first, n, &positions)?;
        field.record_density(&mut rec, &positions, n)?;
        ctx.submit(rec)?;
        let sigma: Vec<f32> = ctx.download(&field.scratch.sigma)?;
        values.extend_from_slice(&sigma[..n as usize]);
        first += n;
    }
    Ok(ScalarGrid {
        res,
        min: aabb.min,
        max: aabb.max,
        values,
    })
}

/// Where the scene box lies in `field`'s input cube (the middle of it when
/// the field spans outer cascades).
fn placement(field: &Field) -> GridPlacement {
    GridPlacement::inner_cascade(field.config.sampling.cascades)
}

/// Colours `mesh`'s vertices with the field's colour network, each seen
/// along minus its (area-weighted) normal, as a camera facing it would (with
/// the mean appearance code, where the model has codes).
pub fn color_vertices(ctx: &Context, field: &Field, aabb: &Aabb, mesh: &mut Mesh) -> Result<()> {
    field.refresh_mean_code(ctx)?;
    let normals = mesh.vertex_normals();
    let size = aabb.size();
    let place = placement(field);
    let (origin, span) = (Vec3::from(place.origin), Vec3::from(place.span));
    let total = mesh.vertices.len() as u32;
    let chunk = field.scratch.capacity.clamp(1, 1 << 20);
    let positions = ctx.create_buffer("mesh vertex positions", 12 * chunk as u64)?;
    let dirs = ctx.create_buffer("mesh vertex view directions", 12 * chunk as u64)?;
    let mut colors = Vec::with_capacity(total as usize);
    let mut first = 0;
    while first < total {
        let n = chunk.min(total - first);
        let range = first as usize..(first + n) as usize;
        let p: Vec<f32> = mesh.vertices[range.clone()]
            .iter()
            .flat_map(|v| {
                (origin + ((*v - aabb.min) / size).clamp(Vec3::ZERO, Vec3::ONE) * span).to_array()
            })
            .collect();
        let d: Vec<f32> = normals[range]
            .iter()
            .flat_map(|n| {
                let d = if *n == Vec3::ZERO { Vec3::NEG_Z } else { -*n };
                d.to_array()
            })
            .collect();
        ctx.upload(&positions, &p)?;
        ctx.upload(&dirs, &d)?;
        let mut rec = ctx.recorder();
        field.record_point_footprint(&mut rec, n)?;
        field.record_forward(&mut rec, &positions, &dirs, Appearance::Mean, n, false)?;
        ctx.submit(rec)?;
        let rgb: Vec<f32> = ctx.download(&field.scratch.rgb)?;
        colors.extend(
            rgb[..3 * n as usize]
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]].map(|v| v.clamp(0.0, 1.0))),
        );
        first += n;
    }
    mesh.colors = colors;
    Ok(())
}

/// The density isosurface at `threshold` of a `resolution` lattice over
/// `aabb`, welded (vertices closer than 1e-4 of a lattice step merged,
/// degenerate triangles dropped), coloured from the field.
pub fn extract_mesh(
    ctx: &Context,
    field: &Field,
    aabb: &Aabb,
    resolution: u32,
    threshold: f32,
) -> Result<Mesh> {
    if !(threshold.is_finite() && threshold > 0.0) {
        return Err(Error::Invalid(format!(
            "mesh: density threshold {threshold} must be a positive number"
        )));
    }
    let res = lattice_resolution(aabb, resolution);
    let grid = sample_density(ctx, field, aabb, res)?;
    let mut mesh = isosurface(&grid, threshold);
    mesh.weld(1e-4 * grid.step().min_element());
    color_vertices(ctx, field, aabb, &mut mesh)?;
    Ok(mesh)
}
