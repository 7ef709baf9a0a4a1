//! The viewer's HTML: the map list (`/`), one map's page (`/view/{map}`), the sign-in page a
//! browser without credentials gets with auth on, and error pages. Pure functions of what
//! they show; every value is HTML-escaped.

use hrmap_proto::MapInfo;

/// Square metres of one tile (76.8 m a side).
const TILE_AREA_M2: f64 = 76.8 * 76.8;

/// `text` with `& < > " '` escaped for HTML text and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

fn page(title: &str, class: &str, head: &str, body: &str) -> String {
    format!(
        "<!doctype html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>{}</title>\n{head}<link rel=\"stylesheet\" href=\"/assets/viewer.css\">\n\
         </head>\n<body class=\"{class}\">\n{body}</body>\n</html>\n",
        escape(title)
    )
}

/// A policy in words: its preset's name (or rule) and parameters.
pub fn policy_text(info: &MapInfo) -> String {
    info.policy.to_string()
}

/// `GET /`: every map with its policy, uploads, tiles and tile area, linking to its page.
pub fn index(maps: &[MapInfo]) -> String {
    let mut rows = String::new();
    for m in maps {
        let name = escape(&m.name);
        match &m.quarantined {
            Some(reason) => rows.push_str(&format!(
                "<tr class=\"quarantined\"><td>{name}</td><td colspan=\"5\">quarantined: {}</td></tr>\n",
                escape(reason)
            )),
            None => rows.push_str(&format!(
                "<tr data-map=\"{name}\"><td><a href=\"/view/{name}\">{name}</a></td><td>{}</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{:.3}</td>\
                 <td class=\"num\">{}</td></tr>\n",
                escape(&policy_text(m)),
                m.uploads,
                m.tiles,
                m.tiles as f64 * TILE_AREA_M2 / 1e6,
                m.last_seq,
            )),
        }
    }
    if maps.is_empty() {
        rows.push_str(
            "<tr><td colspan=\"6\" class=\"muted\">no maps yet (create one with \
             <code>hrmap map create</code>)</td></tr>\n",
        );
    }
    let body = format!(
        "<h1>HRMap</h1>\n<p class=\"muted\">{} map{}. A map's tile area counts the 76.8 m \
         tiles it holds.</p>\n<table class=\"maps\">\n<thead><tr><th>map</th><th>policy</th>\
         <th class=\"num\">uploads</th><th class=\"num\">tiles</th>\
         <th class=\"num\">tile area (km²)</th><th class=\"num\">last upload</th></tr></thead>\n\
         <tbody>\n{rows}</tbody>\n</table>\n",
        maps.len(),
        if maps.len() == 1 { "" } else { "s" },
    );
    page("HRMap maps", "page", "", &body)
}

/// `GET /view/{map}`: the page `viewer.js` fills in.
pub fn view(info: &MapInfo, poll_ms: u64) -> String {
    let name = escape(&info.name);
    let head = "<link rel=\"stylesheet\" href=\"/assets/leaflet.css\">\n";
    let body = format!(
        "<div id=\"map\" data-map=\"{name}\" data-policy=\"{}\" data-poll-ms=\"{poll_ms}\"></div>\n\
         <script src=\"/assets/leaflet.js\"></script>\n<script src=\"/assets/viewer.js\"></script>\n",
        escape(&policy_text(info)),
    );
    page(&format!("{} · HRMap", info.name), "viewer", head, &body)
}

/// The page for a browser whose request was refused for want of credentials: a token form
/// (`--auth tokens`) or what to present (`--auth mtls`), with the server's reason.
pub fn sign_in(reason: &str, mtls: bool) -> String {
    let body = if mtls {
        format!(
            "<h1>HRMap</h1>\n<p>This server takes client certificates: open it with a reader \
             certificate installed in the browser.</p>\n<p class=\"muted\">{}</p>\n",
            escape(reason)
        )
    } else {
        format!(
            "<h1>HRMap</h1>\n<p>Sign in with a reader token (<code>hrmap-server token create \
             --role reader</code>).</p>\n<form id=\"signin\"><input name=\"token\" \
             type=\"password\" autocomplete=\"off\" placeholder=\"hrmap_...\" autofocus> \
             <button type=\"submit\">Sign in</button></form>\n<p id=\"signin-error\" \
             class=\"hrmap-error\"></p>\n<p class=\"muted\">{}</p>\n\
             <script src=\"/assets/signin.js\"></script>\n",
            escape(reason)
        )
    };
    page("HRMap: sign in", "page", "", &body)
}

/// An error page: a heading and the reason.
pub fn error(title: &str, reason: &str) -> String {
    page(
        title,
        "page",
        "",
        &format!(
            "<h1>{}</h1>\n<p>{}</p>\n<p><a href=\"/\">All maps</a></p>\n",
            escape(title),
            escape(reason)
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_core::Policy;

    fn info(name: &str) -> MapInfo {
        MapInfo {
            name: name.into(),
            policy: Policy::paper(),
            uploads: 12,
            tiles: 100,
            last_seq: 40,
            quarantined: None,
        }
    }

    #[test]
    fn the_index_lists_every_map_with_a_link_and_its_figures() {
        let html = index(&[
            info("boston-seaport"),
            MapInfo::quarantined("bad".into(), "policy: <unknown>".into()),
        ]);
        assert!(html.contains("<a href=\"/view/boston-seaport\">boston-seaport</a>"));
        assert!(html.contains("paper (initial 0, S+ 30, S- 1, S_th 24, [0, 255])"));
        // 100 tiles of 76.8 m: 0.590 km².
        assert!(html.contains("<td class=\"num\">0.590</td>"), "{html}");
        assert!(html.contains("quarantined: policy: &lt;unknown&gt;"));
        assert!(index(&[]).contains("no maps yet"));
    }

    #[test]
    fn text_is_escaped() {
        assert_eq!(
            escape("<a href='x'>&\"</a>"),
            "&lt;a href=&#39;x&#39;&gt;&amp;&quot;&lt;/a&gt;"
        );
        assert!(error("no map", "<script>").contains("&lt;script&gt;"));
        assert!(!sign_in("<b>", false).contains("<b>"));
    }
}
