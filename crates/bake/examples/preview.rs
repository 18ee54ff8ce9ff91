//! Bakes a scene and writes a relit preview PNG (a constant sky plus one bright sun texel),
//! to eyeball the camera, shadows and highlights.
//!
//! `cargo run --release -p bake --example preview -- [SCENE|default] [OUT.png] [RES] [R]`

use bake::{BakeSettings, Baker, default_scene, load_scene};
use glam::DVec3;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let scene_arg = args.next().unwrap_or_else(|| "default".into());
    let out_path = args.next().unwrap_or_else(|| "preview.png".into());
    let res: u32 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(128);
    let cube: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(16);
    let scene = if scene_arg == "default" {
        default_scene()
    } else {
        load_scene(std::path::Path::new(&scene_arg))?
    };
    let baker = Baker::new(
        &scene,
        &BakeSettings {
            width: res,
            height: res,
            cube,
            ..BakeSettings::default()
        },
    )?;
    println!("{}", baker.plan());
    let c = baker.cubemap();
    let l = c.lights();
    let sun = c.texel_of(DVec3::new(0.7, 0.8, 0.9).normalize());
    let mut light = vec![0.4f32; l];
    light[sun] = 3.0 / c.solid_angle(sun) as f32;
    let pixels: Vec<u32> = (0..res * res).collect();
    let mut img = image::RgbImage::new(res, res);
    let g = baker.gbuffer();
    for chunk in pixels.chunks(1024) {
        let mut rows = vec![0.0f32; chunk.len() * l];
        baker.rows(chunk, &mut rows)?;
        for (k, &p) in chunk.iter().enumerate() {
            let b: f32 = rows[k * l..(k + 1) * l]
                .iter()
                .zip(&light)
                .map(|(t, l)| t * l)
                .sum();
            let rgb = if g.mask[p as usize] == 1 {
                g.albedo[p as usize].map(|a| a * b)
            } else {
                [0.4, 0.45, 0.55]
            };
            let px = rgb.map(|v| ((v / (1.0 + v)).powf(1.0 / 2.2) * 255.0) as u8);
            img.put_pixel(p % res, p / res, image::Rgb(px));
        }
    }
    img.save(&out_path)?;
    println!("wrote {out_path}");
    Ok(())
}
