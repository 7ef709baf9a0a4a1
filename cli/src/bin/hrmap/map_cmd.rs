//! `hrmap map create|list|get|export|export-vectors|export-raster|import`: managing maps,
//! printing them, moving them, exporting their vectors and rasters.

use hrmap_core::Policy;

use crate::args::{ExportArgs, MapCommand};
use crate::run::connect;

/// Runs one `hrmap map` subcommand.
pub async fn run(command: MapCommand) -> anyhow::Result<()> {
    match command {
        MapCommand::Create {
            server,
            name,
            policy,
            anchor,
        } => {
            let p = policy.policy()?;
            let mut conn = connect(&server).await?;
            let info = conn.admin().create_map(&name, &p).await?;
            println!(
                "created map '{}' with policy {}",
                info.name,
                describe(&info.policy)
            );
            if let Some(a) = anchor {
                let spec = conn.set_map_anchor(&name, &a.to_string(), false).await?;
                println!("anchor {spec}");
            }
        }
        MapCommand::SetAnchor {
            server,
            name,
            anchor,
            force,
        } => {
            let spec = connect(&server)
                .await?
                .set_map_anchor(&name, &anchor.to_string(), force)
                .await?;
            println!("map '{name}' anchor {spec}");
        }
        MapCommand::List { server } => {
            for m in connect(&server).await?.list_maps().await? {
                if let Some(reason) = &m.quarantined {
                    println!("{}\tquarantined: {reason}", m.name);
                    continue;
                }
                println!(
                    "{}\t{}\tuploads={}\ttiles={}",
                    m.name,
                    describe(&m.policy),
                    m.uploads,
                    m.tiles
                );
            }
        }
        MapCommand::Get { server, name } => {
            let mut conn = connect(&server).await?;
            let m = conn.get_map(&name).await?;
            let anchor = conn.get_map_anchor(&name).await?;
            let anchor = anchor.map(|a| format!("\tanchor={a}")).unwrap_or_default();
            println!(
                "{}\t{}\tuploads={}\ttiles={}\tlast_seq={}{anchor}",
                m.name,
                describe(&m.policy),
                m.uploads,
                m.tiles,
                m.last_seq
            );
        }
        MapCommand::Export { server, map, out } => {
            let mut conn = connect(&server).await?;
            let exported = hrmap_cli::commands::export_map(&mut conn, &map).await?;
            if exported.changing {
                eprintln!(
                    "warning: tiles of '{map}' were still changing after {} rounds (uploads \
                     arriving): each tile is as of its last read",
                    hrmap_cli::commands::EXPORT_ROUNDS
                );
            }
            hrmap_cli::formats::map_file::write(&out, &exported.file)?;
            let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
            println!(
                "exported map '{map}': {} tiles, {bytes} bytes to {}",
                exported.file.tiles.len(),
                out.display()
            );
        }
        MapCommand::ExportVectors {
            export:
                ExportArgs {
                    server,
                    map,
                    bbox,
                    anchor,
                    out,
                },
            format: crate::args::VectorFormat::Geojson,
        } => {
            let mut conn = connect(&server).await?;
            let export = hrmap_cli::commands::export_vectors(
                &mut conn,
                &map,
                bbox.as_ref(),
                anchor.as_ref(),
            )
            .await?;
            let text = serde_json::to_string(&export.geojson)?;
            std::fs::write(&out, text + "\n")
                .map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
            let r = export.region;
            println!(
                "exported {} vector elements of map '{map}' ({} x {} pixels from ({}, {})) to {}",
                export.elements.len(),
                r.width,
                r.height,
                r.i0,
                r.j0,
                out.display()
            );
        }
        MapCommand::ExportRaster {
            export:
                ExportArgs {
                    server,
                    map,
                    bbox,
                    anchor,
                    out,
                },
            format: crate::args::RasterFormat::Geotiff,
        } => {
            let mut conn = connect(&server).await?;
            let (r, tiff) =
                hrmap_cli::commands::export_raster(&mut conn, &map, bbox.as_ref(), anchor.as_ref())
                    .await?;
            std::fs::write(&out, &tiff).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
            println!(
                "exported map '{map}' as a GeoTIFF: {} x {} pixels from ({}, {}), {} bytes to {}",
                r.width,
                r.height,
                r.i0,
                r.j0,
                tiff.len(),
                out.display()
            );
        }
        MapCommand::Import { server, file, name } => {
            let map_file = hrmap_cli::formats::map_file::read(&file)?;
            let mut conn = connect(&server).await?;
            let info =
                hrmap_cli::commands::import_map(&mut conn, &map_file, name.as_deref()).await?;
            println!(
                "imported map '{}' with policy {}: {} tiles from {}",
                info.name,
                describe(&info.policy),
                map_file.tiles.len(),
                file.display()
            );
        }
    }
    Ok(())
}

/// The policy's preset name (or rule) and every parameter.
fn describe(p: &Policy) -> String {
    let q = &p.params;
    format!(
        "{} (initial={} s_plus={} s_minus={} s_th={} v_min={} v_max={})",
        p.label(),
        q.initial,
        q.s_plus,
        q.s_minus,
        q.s_th,
        q.v_min,
        q.v_max
    )
}
