// HRMap viewer: one map over its tile pictures (Leaflet, metric CRS), live.
//
// Frame: Leaflet's lat/lng are the map's y/x in metres. Zoom 0 shows tiles at their own
// resolution (0.3 m per screen pixel); zoom -L shows the level-L pictures, each covering
// 2^L x 2^L tiles; zooms above 0 enlarge the level-0 pictures. Every second the page asks
// /maps/{map}/live.json for the tiles whose version changed and for the latest uploads, then
// reloads the pictures of the changed tiles (their URL carries the version) and redraws the
// upload poses. Over the pictures, the map's vectors (/maps/{map}/vectors.geojson of the view,
// when it is at most VECTOR_VIEW_M across) in the class colours, per class as the toggles say;
// the first view fits the map's tiles (zoom in quarter steps).
(function () {
  "use strict";
  const RES_M = 0.3;
  const TILE_PX = 256;
  const TILE_M = RES_M * TILE_PX;
  const MAX_LEVEL = 8;
  const CLASS_NAMES = ["divider", "ped_crossing", "boundary"];
  const CLASS_COLOURS = ["#ff3030", "#3080ff", "#30d030"];

  const el = document.getElementById("map");
  const name = el.dataset.map;
  const pollMs = Number(el.dataset.pollMs || 1000);
  const base = "/maps/" + encodeURIComponent(name);

  const crs = L.extend({}, L.CRS.Simple, {
    transformation: new L.Transformation(1 / RES_M, 0, -1 / RES_M, 0),
  });
  const map = L.map(el, {
    crs: crs,
    minZoom: -MAX_LEVEL,
    maxZoom: 3,
    zoomSnap: 0.25,
    attributionControl: false,
  });

  // Tile versions: "tx,ty" -> version, and per level "lx,ly" -> the largest version under it.
  const versions = new Map();
  let levels = [];
  let head = 0;
  let classes = 0b111;

  function rebuildLevels() {
    levels = [];
    for (let l = 0; l <= MAX_LEVEL; l++) levels.push(new Map());
    for (const [key, v] of versions) {
      const [tx, ty] = key.split(",").map(Number);
      for (let l = 0; l <= MAX_LEVEL; l++) {
        const k = (tx >> l) + "," + (ty >> l);
        const m = levels[l];
        if (!(m.get(k) >= v)) m.set(k, v);
      }
    }
  }

  function tileUrl(level, x, y, v) {
    return base + "/levels/" + level + "/" + x + "/" + y + ".png?classes=" + classes + "&v=" + v;
  }

  // The pictures on screen, by "level/x/y".
  const shown = new Map();

  function show(img) {
    const [level, x, y] = img.dataset.key.split("/").map(Number);
    const v = levels[level].get(x + "," + y) || 0;
    const want = v ? tileUrl(level, x, y, v) : "";
    if (img.dataset.src === want) return;
    img.dataset.src = want;
    img.dataset.v = String(v);
    img.dataset.loaded = "0";
    if (want) {
      img.src = want;
    } else {
      img.removeAttribute("src");
    }
  }

  const TileLayer = L.GridLayer.extend({
    createTile: function (coords, done) {
      const img = document.createElement("img");
      img.className = "hrmap-tile";
      img.alt = "";
      const level = Math.max(0, -coords.z);
      // Screen tile rows grow southwards: row -1 is the tile row just north of y = 0.
      img.dataset.key = level + "/" + coords.x + "/" + (-coords.y - 1);
      img.onload = function () {
        img.dataset.loaded = "1";
        done(null, img);
      };
      img.onerror = function () {
        img.dataset.loaded = "error";
        done(new Error("tile " + img.dataset.key), img);
      };
      shown.set(img.dataset.key, img);
      show(img);
      if (!img.dataset.src) setTimeout(function () { done(null, img); }, 0);
      return img;
    },
  });
  const tiles = new TileLayer({ tileSize: TILE_PX, maxNativeZoom: 0, minZoom: -MAX_LEVEL, keepBuffer: 1 });
  tiles.on("tileunload", function (e) {
    if (shown.get(e.tile.dataset.key) === e.tile) shown.delete(e.tile.dataset.key);
  });
  tiles.addTo(map);

  // Upload poses: a dot and an 8 m heading line each, one colour per vehicle.
  const poses = L.layerGroup().addTo(map);
  function vehicleColour(id) {
    // FNV-1a, then the golden-ratio hue sequence: nearby ids get far-apart hues.
    let h = 2166136261;
    for (let i = 0; i < id.length; i++) h = Math.imul(h ^ id.charCodeAt(i), 16777619) >>> 0;
    return "hsl(" + Math.round(((h * 0.618033988749895) % 1) * 360) + ", 95%, 62%)";
  }
  function drawPoses(uploads) {
    poses.clearLayers();
    // Newest first: the first pose of each vehicle is where it is now.
    const latest = new Set();
    for (const u of uploads) {
      const colour = vehicleColour(u.vehicle_id);
      const at = L.latLng(u.y_m, u.x_m);
      const now = !latest.has(u.vehicle_id);
      latest.add(u.vehicle_id);
      if (now) {
        const ahead = L.latLng(u.y_m + 8 * Math.sin(u.yaw_rad), u.x_m + 8 * Math.cos(u.yaw_rad));
        L.polyline([at, ahead], { color: colour, weight: 2, interactive: false, className: "hrmap-heading" }).addTo(poses);
      }
      L.circleMarker(at, {
        radius: now ? 5 : 2, color: colour, weight: now ? 2 : 0, fillOpacity: now ? 0.9 : 0.6,
        className: "hrmap-pose",
      }).bindTooltip(u.vehicle_id + " · upload " + u.seq).addTo(poses);
    }
  }

  // Vectors of the view: fetched again when the view moves, the map changes or a toggle does.
  const VECTOR_VIEW_M = 600;
  let showVectors = true;
  const vectorLayer = L.layerGroup().addTo(map);
  let vectorFetch = 0;
  async function drawVectors() {
    const seq = ++vectorFetch;
    const note = document.getElementById("hrmap-vectors");
    if (!showVectors) {
      vectorLayer.clearLayers();
      note.textContent = "";
      return;
    }
    const b = map.getBounds();
    const box = [b.getWest(), b.getSouth(), b.getEast(), b.getNorth()];
    if (box[2] - box[0] > VECTOR_VIEW_M || box[3] - box[1] > VECTOR_VIEW_M) {
      vectorLayer.clearLayers();
      note.textContent = "vectors: zoom in to " + VECTOR_VIEW_M + " m";
      note.dataset.count = "";
      return;
    }
    try {
      const bbox = box.map(function (v) { return v.toFixed(1); }).join(",");
      const r = await fetch(base + "/vectors.geojson?bbox=" + bbox, { credentials: "same-origin", cache: "no-store" });
      if (!r.ok) throw new Error(r.status + " " + (await r.text()).trim());
      const g = await r.json();
      if (seq !== vectorFetch) return;
      vectorLayer.clearLayers();
      const shownClasses = g.features.filter(function (f) {
        return classes & (1 << CLASS_NAMES.indexOf(f.properties.class));
      });
      L.geoJSON({ type: "FeatureCollection", features: shownClasses }, {
        coordsToLatLng: function (c) { return L.latLng(c[1], c[0]); },
        style: function (f) {
          return {
            color: CLASS_COLOURS[CLASS_NAMES.indexOf(f.properties.class)], weight: 2, opacity: 0.95,
            fill: false, interactive: false, className: "hrmap-vector",
          };
        },
      }).addTo(vectorLayer);
      note.textContent = "vectors: " + shownClasses.length + " in view";
      note.dataset.count = String(shownClasses.length);
    } catch (e) {
      note.textContent = "vectors failed: " + e.message;
    }
  }
  map.on("moveend", drawVectors);

  // Controls: scale bar, cursor position, class toggles, status.
  L.control.scale({ imperial: false, metric: true, maxWidth: 200 }).addTo(map);

  const Info = L.Control.extend({
    onAdd: function () {
      const div = L.DomUtil.create("div", "hrmap-panel");
      L.DomEvent.disableClickPropagation(div);
      const title = L.DomUtil.create("div", "hrmap-title", div);
      title.textContent = name;
      const toggles = L.DomUtil.create("div", "hrmap-classes", div);
      CLASS_NAMES.forEach(function (cls, k) {
        const label = L.DomUtil.create("label", "", toggles);
        const box = L.DomUtil.create("input", "", label);
        box.type = "checkbox";
        box.checked = true;
        box.name = cls;
        box.addEventListener("change", function () {
          classes = box.checked ? classes | (1 << k) : classes & ~(1 << k);
          refreshAll();
          drawVectors();
        });
        const swatch = L.DomUtil.create("span", "hrmap-swatch", label);
        swatch.style.background = CLASS_COLOURS[k];
        label.appendChild(document.createTextNode(cls));
      });
      const vectorToggle = L.DomUtil.create("label", "", toggles);
      const vbox = L.DomUtil.create("input", "", vectorToggle);
      vbox.type = "checkbox";
      vbox.checked = true;
      vbox.name = "vectors";
      vbox.addEventListener("change", function () {
        showVectors = vbox.checked;
        drawVectors();
      });
      vectorToggle.appendChild(document.createTextNode("vectors"));
      L.DomUtil.create("div", "hrmap-vectors", div).id = "hrmap-vectors";
      L.DomUtil.create("div", "hrmap-cursor", div).id = "hrmap-cursor";
      L.DomUtil.create("div", "hrmap-status", div).id = "hrmap-status";
      return div;
    },
  });
  new Info({ position: "topright" }).addTo(map);
  const cursor = document.getElementById("hrmap-cursor");
  const status = document.getElementById("hrmap-status");
  cursor.textContent = "x -, y - (m)";
  map.on("mousemove", function (e) {
    cursor.textContent = "x " + e.latlng.lng.toFixed(1) + " m, y " + e.latlng.lat.toFixed(1) + " m";
  });

  function refreshAll() {
    for (const img of shown.values()) show(img);
  }

  function extent() {
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (const key of versions.keys()) {
      const [tx, ty] = key.split(",").map(Number);
      x0 = Math.min(x0, tx); y0 = Math.min(y0, ty);
      x1 = Math.max(x1, tx + 1); y1 = Math.max(y1, ty + 1);
    }
    return x0 === Infinity ? null : L.latLngBounds([y0 * TILE_M, x0 * TILE_M], [y1 * TILE_M, x1 * TILE_M]);
  }

  let first = true;
  let polls = 0;
  async function poll() {
    try {
      const r = await fetch(base + "/live.json?since=" + head, { credentials: "same-origin", cache: "no-store" });
      if (!r.ok) throw new Error(r.status + " " + (await r.text()).trim());
      const live = await r.json();
      let changed = 0;
      for (const [tx, ty, v] of live.tiles) {
        const key = tx + "," + ty;
        if (versions.get(key) !== v) {
          versions.set(key, v);
          changed++;
        }
      }
      head = Math.max(head, live.head);
      if (changed || first) rebuildLevels();
      if (first) {
        const bounds = extent();
        if (bounds) map.fitBounds(bounds); else map.setView([0, 0], 0);
        first = false;
      } else if (changed) {
        refreshAll();
        drawVectors();
      }
      drawPoses(live.uploads);
      polls++;
      status.textContent = versions.size + " tiles · upload " + head + " · " + live.uploads.length + " recent poses";
      status.dataset.polls = String(polls);
      status.dataset.head = String(head);
      status.classList.remove("hrmap-error");
    } catch (e) {
      status.textContent = "update failed: " + e.message;
      status.classList.add("hrmap-error");
    }
    setTimeout(poll, pollMs);
  }
  rebuildLevels();
  poll();
})();
