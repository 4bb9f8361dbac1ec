//! `uprise terrain`: generate a terrain tile and write a shaded image of its heightmap.

use std::path::{Path, PathBuf};

use clap::Args;
use glam::DVec3;
use uprise_sim::{Ground, Terrain, TerrainConfig, TerrainKind};

/// Arguments of `uprise terrain`.
#[derive(Args)]
pub struct TerrainArgs {
    /// flat, boxes, rough, slopes, stairs or stairs-inv.
    #[arg(long, default_value = "stairs")]
    kind: String,
    /// Difficulty in [0, 1].
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    difficulty: f64,
    /// Seed of the random terrains.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output image (PNG).
    #[arg(long)]
    png: PathBuf,
    /// Image side in pixels.
    #[arg(long, default_value_t = 640, value_parser = crate::count_in::<u32>(16, 8192))]
    size: u32,
}

/// Blue (low) -> green -> yellow -> white (high).
fn colormap(t: f64) -> DVec3 {
    let stops = [
        DVec3::new(0.15, 0.25, 0.65),
        DVec3::new(0.20, 0.60, 0.35),
        DVec3::new(0.85, 0.80, 0.30),
        DVec3::new(0.97, 0.97, 0.95),
    ];
    let x = t.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (x as usize).min(stops.len() - 2);
    stops[i].lerp(stops[i + 1], x - i as f64)
}

/// Renders one tile of `terrain` as RGB rows: colour by height, shaded by the surface normal.
pub fn render_tile(terrain: &Terrain, size: u32) -> Vec<u8> {
    let (lo, hi) = terrain.field.range();
    let span = (hi - lo).max(1e-6);
    let light = DVec3::new(-1.0, -0.6, 1.5).normalize();
    let half = 0.5 * terrain.tile_size;
    let mut rgb = Vec::with_capacity((size * size * 3) as usize);
    for py in 0..size {
        for px in 0..size {
            let x = -half + (px as f64 + 0.5) / size as f64 * terrain.tile_size;
            // Image rows go down, world y goes up.
            let y = half - (py as f64 + 0.5) / size as f64 * terrain.tile_size;
            let (z, n) = terrain.height_normal(x, y);
            let shade = 0.35 + 0.65 * n.dot(light).max(0.0);
            let c = colormap((z - lo) / span) * shade;
            rgb.extend([
                (c.x * 255.0) as u8,
                (c.y * 255.0) as u8,
                (c.z * 255.0) as u8,
            ]);
        }
    }
    rgb
}

/// Writes an RGB image as PNG, atomically (a temporary file renamed into place), naming the
/// command that made it in a `Software` text chunk (`uprise terrain`: [`is_terrain_png`]).
pub fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    rgb: &[u8],
    software: &str,
) -> Result<(), String> {
    let tmp = path.with_extension("png.tmp");
    let result = (|| -> Result<(), String> {
        let file = std::fs::File::create(&tmp).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // Charts and shaded maps compress several times smaller with per-row filters.
        enc.set_compression(png::Compression::Best);
        enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        enc.add_text_chunk("Software".into(), software.into())
            .map_err(|e| e.to_string())?;
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(rgb).map_err(|e| e.to_string())?;
        w.finish().map_err(|e| e.to_string())?;
        std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// The `Software` text of the images `uprise terrain` writes.
const TERRAIN_SOFTWARE: &str = "uprise terrain";

/// An image `uprise terrain` wrote: a PNG whose first chunks hold its `Software` text. A
/// photo, a figure or any other PNG at that path is not replaced.
fn is_terrain_png(head: &[u8]) -> bool {
    let tag = [b"tEXtSoftware\0".as_slice(), TERRAIN_SOFTWARE.as_bytes()].concat();
    crate::is_png(head) && head.windows(tag.len()).any(|w| w == tag)
}

/// Runs `uprise terrain`.
pub fn run(args: TerrainArgs) -> Result<(), Box<dyn std::error::Error>> {
    let names: Vec<&str> = TerrainKind::ALL.iter().map(|k| k.name()).collect();
    let kind = TerrainKind::parse(&args.kind)
        .ok_or_else(|| format!("unknown terrain '{}': use one of {names:?}", args.kind))?;
    if !(0.0..=1.0).contains(&args.difficulty) {
        return Err(format!("--difficulty must be in [0, 1], got {}", args.difficulty).into());
    }
    crate::check_replaceable(
        &args.png,
        "--png",
        "a terrain image this version of uprise wrote (earlier ones carry no mark: remove it)",
        is_terrain_png,
    )?;
    let terrain = Terrain::generate(
        &[kind],
        args.difficulty,
        1,
        1,
        args.seed,
        &TerrainConfig::default(),
    );
    let rgb = render_tile(&terrain, args.size);
    if let Some(dir) = args.png.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("--png {}: {e}", dir.display()))?;
    }
    write_png(&args.png, args.size, args.size, &rgb, TERRAIN_SOFTWARE)
        .map_err(|e| format!("--png {e}"))?;
    let (lo, hi) = terrain.field.range();
    println!(
        "{} (difficulty {}, seed {}): 8 m x 8 m, heights {lo:.3} .. {hi:.3} m -> {}",
        kind.name(),
        args.difficulty,
        args.seed,
        args.png.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_an_image_and_replaces_only_an_image() {
        let dir = std::env::temp_dir().join(format!("uprise-terrain-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let args = |png: &Path| TerrainArgs {
            kind: "stairs".into(),
            difficulty: 0.5,
            seed: 0,
            png: png.to_path_buf(),
            size: 32,
        };
        let png = dir.join("t.png");
        run(args(&png)).unwrap();
        run(args(&png)).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert!(crate::is_png(&bytes) && bytes.len() > 100);
        let notes = dir.join("notes.png");
        std::fs::write(&notes, "my notes\n").unwrap();
        let e = run(args(&notes)).unwrap_err().to_string();
        assert!(e.contains("--png") && e.contains("notes.png"), "{e}");
        assert_eq!(std::fs::read_to_string(&notes).unwrap(), "my notes\n");
        // Another program's PNG, and a figure of ours that is no terrain: kept.
        let photo = dir.join("photo.png");
        let theirs = [b"\x89PNG\r\n\x1a\n".as_slice(), b"\0\0\0\rIHDR..."].concat();
        std::fs::write(&photo, &theirs).unwrap();
        let figure = dir.join("figure.png");
        write_png(&figure, 2, 2, &[0; 12], "uprise report").unwrap();
        let figure_bytes = std::fs::read(&figure).unwrap();
        for (path, bytes) in [(&photo, &theirs), (&figure, &figure_bytes)] {
            let e = run(args(path)).unwrap_err().to_string();
            assert!(
                e.contains("not a terrain image this version of uprise wrote"),
                "{e}"
            );
            assert_eq!(&std::fs::read(path).unwrap(), bytes);
        }
        // A folder that is not there yet is made.
        run(args(&dir.join("new/t.png"))).unwrap();
        assert!(is_terrain_png(
            &std::fs::read(dir.join("new/t.png")).unwrap()
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
