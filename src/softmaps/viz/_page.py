"""The page of the interactive viewer: its HTML template and its JavaScript application.

:func:`softmaps.viz.html.view_html` fills the placeholders ``@@TITLE@@``, ``@@INFO@@``,
``@@DATA@@`` (the JSON payload), ``@@APP@@`` (:data:`APP_JS`) and ``@@PLOTLYJS@@``. The colour
rule of the superposition mode in :data:`APP_JS` is the one of
:func:`softmaps.viz._common.superpose`.
"""
from __future__ import annotations

TEMPLATE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>@@TITLE@@</title>
<style>
 body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
        color: #222; background: #fff; }
 header { padding: 8px 14px 4px 14px; }
 h1 { font-size: 17px; margin: 0 0 2px 0; font-weight: 600; }
 .info { font-size: 12.5px; color: #555; }
 .controls { display: flex; flex-wrap: wrap; gap: 14px; align-items: center; font-size: 13px;
             padding: 6px 14px; border-bottom: 1px solid #e5e5e5; }
 .controls button { font-size: 13px; padding: 2px 10px; }
 #status { padding: 5px 14px; font-size: 13.5px; min-height: 20px; }
 #legend { padding: 0 14px; font-size: 12.5px; min-height: 18px; }
 #legend span.sw { display: inline-block; width: 11px; height: 11px; margin: 0 4px 0 10px;
                   border-radius: 2px; vertical-align: -1px; }
 .labels { display: flex; font-size: 13px; font-weight: 600; color: #444; }
 .labels div { flex: 1; text-align: center; }
 #plot { width: 100%; height: calc(100vh - 150px); min-height: 420px; }
</style>
</head>
<body>
<header>
 <h1>@@TITLE@@</h1>
 <div class="info">@@INFO@@</div>
</header>
<div class="controls">
 <label><input type="checkbox" id="superpose"> superpose several patches (Figure 1)</label>
 <label>values <select id="scale">
   <option value="probability">probability of each patch</option>
   <option value="density">density (probability / area)</option></select></label>
 <label><input type="checkbox" id="boundaries" checked> patch boundaries</label>
 <label><input type="checkbox" id="link"> link cameras</label>
 <button id="clear">clear</button>
</div>
<div id="status">Click a patch on either surface to see where it maps.</div>
<div id="legend"></div>
<div class="labels"><div id="label-source"></div><div id="label-target"></div></div>
<div id="plot"></div>
<script>@@PLOTLYJS@@</script>
<script type="application/json" id="softmaps-data">@@DATA@@</script>
<script>@@APP@@</script>
</body>
</html>
"""

APP_JS = r"""
(function () {
"use strict";
var D = JSON.parse(document.getElementById("softmaps-data").textContent);
var TYPES = {f4: Float32Array, f8: Float64Array, u1: Uint8Array, u2: Uint16Array, u4: Uint32Array};
function decode(b64, t) {
  var bin = atob(b64), u8 = new Uint8Array(bin.length);
  for (var i = 0; i < bin.length; i++) u8[i] = bin.charCodeAt(i);
  return new TYPES[t](u8.buffer);
}
var N1 = D.N1, N2 = D.N2, A = decode(D.A, "f8");
var S = {};
["source", "target"].forEach(function (side) {
  var s = D.sides[side], V = decode(s.V, "f4"), n = s.nv;
  var x = new Float32Array(n), y = new Float32Array(n), z = new Float32Array(n);
  for (var v = 0; v < n; v++) { x[v] = V[3 * v]; y[v] = V[3 * v + 1]; z[v] = V[3 * v + 2]; }
  var F = decode(s.F, s.Fdtype), m = s.nf;
  var I = new Uint32Array(m), J = new Uint32Array(m), K = new Uint32Array(m);
  for (var f = 0; f < m; f++) { I[f] = F[3 * f]; J[f] = F[3 * f + 1]; K[f] = F[3 * f + 2]; }
  var B = decode(s.boundary, "f4"), bx = [], by = [], bz = [];
  for (var e = 0; e < s.nseg; e++) {
    bx.push(B[6 * e], B[6 * e + 3], null); by.push(B[6 * e + 1], B[6 * e + 4], null);
    bz.push(B[6 * e + 2], B[6 * e + 5], null);
  }
  var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (v = 0; v < n; v++) for (var c = 0; c < 3; c++) {
    lo[c] = Math.min(lo[c], V[3 * v + c]); hi[c] = Math.max(hi[c], V[3 * v + c]);
  }
  S[side] = {meta: s, n: n, x: x, y: y, z: z, i: I, j: J, k: K, bx: bx, by: by, bz: bz,
             labels: decode(s.labels, s.ldtype), N: s.N, areas: s.areas, lo: lo, hi: hi};
});
var OTHER = {source: "target", target: "source"};
var TRACE = {source: 0, target: 2};

function hexRgb(h) { return [parseInt(h.substr(1, 2), 16), parseInt(h.substr(3, 2), 16),
                             parseInt(h.substr(5, 2), 16)]; }
var BASE = hexRgb(D.base), PAL = D.palette.map(hexRgb);
function rgbStr(c) { return "rgb(" + Math.round(c[0]) + "," + Math.round(c[1]) + "," +
                     Math.round(c[2]) + ")"; }
function pastel(p) {  // a light, distinct colour per patch for the unselected view
  var h = (p * 0.618033988749895) % 1, s = 0.35, l = 0.78;
  var q = l < 0.5 ? l * (1 + s) : l + s - l * s, pp = 2 * l - q;
  function hue(t) { t = (t + 1) % 1; if (t < 1 / 6) return pp + (q - pp) * 6 * t;
    if (t < 0.5) return q; if (t < 2 / 3) return pp + (q - pp) * (2 / 3 - t) * 6; return pp; }
  return [255 * hue(h + 1 / 3), 255 * hue(h), 255 * hue(h - 1 / 3)];
}

// The soft map of one patch: forward (row of A) from the source, backward (column) from the target.
function distribution(side, p) {
  var out, s = 0, q;
  if (side === "source") { out = new Array(N2); for (q = 0; q < N2; q++) { out[q] = A[p * N2 + q]; s += out[q]; } }
  else { out = new Array(N1); for (q = 0; q < N1; q++) { out[q] = A[q * N2 + p]; s += out[q]; } }
  for (q = 0; q < out.length; q++) out[q] = s > 0 ? out[q] / s : 1 / out.length;
  return out;
}
function scaled(dist, side, scale) {
  if (scale !== "density") return dist.slice();
  var a = S[side].areas;
  return dist.map(function (v, q) { return a[q] > 0 ? v / a[q] : 0; });
}

var state = {mode: "single", selectedSide: null, selectedPatch: null, selectedVertex: null,
             selectedPatches: [], shownSide: null, direction: null, distribution: null,
             distributions: [], intensity: null, scale: "probability", clicks: 0};
window.softmapsState = state;

function patchColours(side) {
  var L = S[side].labels, out = new Array(S[side].n);
  var cache = {};
  for (var v = 0; v < out.length; v++) {
    var p = L[v]; if (!(p in cache)) cache[p] = rgbStr(pastel(p)); out[v] = cache[p];
  }
  return out;
}
function selectionColours(side, patches) {
  var L = S[side].labels, out = new Array(S[side].n), col = {};
  patches.forEach(function (p, k) {
    col[p] = rgbStr(state.mode === "superpose" ? PAL[k % PAL.length] : [31, 119, 180]);
  });
  var base = rgbStr(BASE);
  for (var v = 0; v < out.length; v++) out[v] = (L[v] in col) ? col[L[v]] : base;
  return out;
}
function superposedColours(side, dists) {  // same rule as softmaps.viz._common.superpose
  var L = S[side].labels, n = S[side].n, out = new Array(n), per = new Array(S[side].N);
  var w = dists.map(function (d) { var m = Math.max.apply(null, d);
    return d.map(function (x) { return m > 0 ? x / m : 0; }); });
  for (var q = 0; q < per.length; q++) {  // one colour per patch, then spread over its vertices
    var best = 0, mx = 0;
    for (var k = 0; k < w.length; k++) { if (w[k][q] > mx) { mx = w[k][q]; best = k; } }
    var c = PAL[best % PAL.length], rgb = [0, 0, 0];
    for (var ch = 0; ch < 3; ch++) rgb[ch] = BASE[ch] * (1 - mx) + c[ch] * mx;
    per[q] = rgbStr(rgb);
  }
  for (var v = 0; v < n; v++) out[v] = per[L[v]];
  return out;
}

var showBoundaries = true;
function meshTrace(side, scene) {
  var s = S[side];
  if (s.meta.nf === 0)  // a point cloud: markers, coloured in asMarkers()
    return {type: "scatter3d", mode: "markers", name: side, scene: scene, x: s.x, y: s.y,
            z: s.z, hoverinfo: "none", showlegend: false,
            marker: {size: s.n > 20000 ? 1.5 : s.n > 5000 ? 2.5 : 3.5}};
  return {type: "mesh3d", name: side, scene: scene, x: s.x, y: s.y, z: s.z, i: s.i, j: s.j, k: s.k,
          flatshading: false, showscale: false, hoverinfo: "none",
          lighting: {ambient: 0.8, diffuse: 0.45, specular: 0.05, roughness: 0.8, fresnel: 0.05},
          lightposition: {x: 1e5, y: 1e5, z: 2e5}};
}
function boundaryTrace(side, scene) {
  var s = S[side];
  return {type: "scatter3d", mode: "lines", scene: scene, x: s.bx, y: s.by, z: s.bz,
          line: {color: "rgba(40,40,40,0.75)", width: 2}, hoverinfo: "skip", showlegend: false,
          visible: showBoundaries};
}
var traces = [meshTrace("source", "scene"), boundaryTrace("source", "scene"),
              meshTrace("target", "scene2"), boundaryTrace("target", "scene2")];

function sceneLayout(side, x0, x1) {
  var s = S[side], m = s.meta, c = [0, 1, 2].map(function (a) { return (s.lo[a] + s.hi[a]) / 2; });
  var ax = {visible: false, showspikes: false};
  return {domain: {x: [x0, x1], y: [0, 1]}, aspectmode: "data", xaxis: ax, yaxis: ax, zaxis: ax,
          dragmode: "orbit", uirevision: side,
          camera: {eye: {x: m.camera[0], y: m.camera[1], z: m.camera[2]},
                   up: {x: m.up[0], y: m.up[1], z: m.up[2]}, center: {x: 0, y: 0, z: 0}}};
}
var layout = {margin: {l: 0, r: 0, t: 0, b: 0}, showlegend: false, uirevision: "keep",
              scene: sceneLayout("source", 0, 0.49), scene2: sceneLayout("target", 0.51, 1),
              paper_bgcolor: "#fff"};
var config = {displaylogo: false, responsive: true, scrollZoom: true,
              modeBarButtonsToRemove: ["resetCameraLastSave3d"]};

// A point cloud's trace: the colours a mesh takes per vertex go to its markers.
function asMarkers(tr) {
  var m = Object.assign({}, tr.marker);
  if (tr.intensity) {
    m.color = Array.from(tr.intensity); m.colorscale = tr.colorscale;
    m.cmin = tr.cmin; m.cmax = tr.cmax;
    m.showscale = true; m.colorbar = tr.colorbar;
  } else { m.color = tr.vertexcolor; m.showscale = false; }
  ["vertexcolor", "intensity", "intensitymode", "colorscale", "cmin", "cmax", "showscale",
   "colorbar"].forEach(function (k) { delete tr[k]; });
  tr.marker = m;
  return tr;
}
function fmt(x) { return x >= 0.01 ? x.toFixed(3) : x.toExponential(2); }
function argmax(a) { var b = 0; for (var q = 1; q < a.length; q++) if (a[q] > a[b]) b = q; return b; }

function render() {
  var sides = ["source", "target"], status = document.getElementById("status");
  var legend = document.getElementById("legend");
  var trs = traces.map(function (t) { return Object.assign({}, t); });
  trs[1].visible = trs[3].visible = showBoundaries;
  state.distributions = []; state.distribution = null; state.intensity = null;
  state.shownSide = null; state.direction = null;
  legend.innerHTML = "";
  if (state.selectedSide === null) {
    sides.forEach(function (side) { trs[TRACE[side]].vertexcolor = patchColours(side); });
    status.textContent = "Click a patch on either surface to see where it maps." +
      (state.mode === "superpose" ? " Each click adds a patch in a new colour." : "");
  } else {
    var sel = state.selectedSide, shown = OTHER[sel];
    state.shownSide = shown; state.direction = sel === "source" ? "forward" : "backward";
    state.distributions = state.selectedPatches.map(function (p) { return distribution(sel, p); });
    trs[TRACE[sel]].vertexcolor = selectionColours(sel, state.selectedPatches);
    var t = trs[TRACE[shown]];
    if (state.mode === "single") {
      var d = state.distributions[0], vals = scaled(d, shown, state.scale), L = S[shown].labels;
      var inten = new Float32Array(S[shown].n);
      for (var v = 0; v < inten.length; v++) inten[v] = vals[L[v]];
      state.distribution = d; state.intensity = Array.from(inten);
      var mx = Math.max.apply(null, vals);
      t.intensity = inten; t.intensitymode = "vertex"; t.cmin = 0; t.cmax = mx > 0 ? mx : 1;
      t.colorscale = D.scale; t.showscale = true;
      t.colorbar = {title: {text: state.scale === "density" ? "probability / area" :
                                                             "probability", side: "right"},
                    x: shown === "target" ? 1.0 : 0.47, xanchor: "right", len: 0.7,
                    thickness: 14, tickformat: ".2~g"};
      var best = argmax(d);
      status.textContent = (sel === "source" ? "Source" : "Target") + " patch " +
        state.selectedPatch + " \u2192 " + state.direction + " soft map on the " + shown +
        ": most likely " + shown + " patch " + best + " (p = " + fmt(d[best]) + ")" +
        ", " + d.filter(function (x) { return x >= 0.01; }).length + " patches with p \u2265 0.01.";
    } else {
      t.vertexcolor = superposedColours(shown, state.distributions);
      status.textContent = state.selectedPatches.length + " " + sel + " patch" +
        (state.selectedPatches.length > 1 ? "es" : "") + " superposed on the " + shown +
        " (each scaled to its own maximum; where they overlap, the strongest is shown). Click more, or on the " + shown +
        " to start over from there.";
      state.selectedPatches.forEach(function (p, k) {
        var sw = document.createElement("span"); sw.className = "sw";
        sw.style.background = D.palette[k % D.palette.length]; legend.appendChild(sw);
        legend.appendChild(document.createTextNode(sel + " patch " + p));
      });
    }
  }
  // A mesh that changes between colour scale and vertex colours gets a new WebGL object (a new
  // uid): plotly's mesh keeps the old colour-scale texture otherwise and mixes the two.
  sides.forEach(function (side) {
    var tr = trs[TRACE[side]]; tr.uid = side + (tr.intensity ? "-scale" : "-colours");
    if (tr.type === "scatter3d") trs[TRACE[side]] = asMarkers(tr);
  });
  var note = {source: "", target: ""};
  if (state.shownSide) { note[state.selectedSide] = " (selection)";
                         note[state.shownSide] = " (" + state.direction + " soft map)"; }
  sides.forEach(function (side) {
    document.getElementById("label-" + side).textContent =
      side + ": " + S[side].meta.name + " \u2014 " + S[side].N + " patches" + note[side];
  });
  return Plotly.react(gd, trs, layout, config).then(function () {
    document.body.setAttribute("data-softmaps-clicks", String(state.clicks));
  });
}

function select(side, patch, vertex) {
  if (side !== "source" && side !== "target") throw new Error("side must be source or target");
  patch = Number(patch);
  if (!(patch >= 0 && patch < S[side].N)) throw new Error("no patch " + patch + " on " + side);
  if (state.mode === "single" || state.selectedSide !== side) {
    state.selectedPatches = [patch];
  } else {
    var at = state.selectedPatches.indexOf(patch);
    if (at >= 0) state.selectedPatches.splice(at, 1); else state.selectedPatches.push(patch);
    if (!state.selectedPatches.length) { return clear(); }
  }
  state.selectedSide = side; state.selectedPatch = patch;
  state.selectedVertex = vertex === undefined ? null : vertex;
  state.clicks += 1;
  return render();
}
function clear() {
  state.selectedSide = null; state.selectedPatch = null; state.selectedVertex = null;
  state.selectedPatches = [];
  return render();
}
function setMode(mode) {
  if (mode !== "single" && mode !== "superpose") throw new Error("mode is single or superpose");
  state.mode = mode; document.getElementById("superpose").checked = mode === "superpose";
  if (mode === "single" && state.selectedPatches.length > 1)
    state.selectedPatches = [state.selectedPatch];
  return render();
}
function nearestVertex(side, x, y, z) {
  var s = S[side], best = 0, bd = Infinity;
  for (var v = 0; v < s.n; v++) {
    var d = (s.x[v] - x) * (s.x[v] - x) + (s.y[v] - y) * (s.y[v] - y) + (s.z[v] - z) * (s.z[v] - z);
    if (d < bd) { bd = d; best = v; }
  }
  return best;
}
// Page pixel position of a vertex in the current camera (for scripted real mouse clicks).
function project(side, vertex) {
  var sc = gd._fullLayout[side === "source" ? "scene" : "scene2"]._scene;
  var cp = sc.glplot.cameraParams, ds = sc.dataScale, s = S[side];
  var p = [s.x[vertex] * ds[0], s.y[vertex] * ds[1], s.z[vertex] * ds[2], 1];
  function mul(m, a) { var r = [0, 0, 0, 0];
    for (var i = 0; i < 4; i++) for (var n = 0; n < 4; n++) r[n] += m[4 * i + n] * a[i]; return r; }
  var c = mul(cp.projection, mul(cp.view, mul(cp.model, p)));
  var rect = sc.glplot.canvas.getBoundingClientRect();
  return {x: rect.left + (c[0] / c[3] + 1) / 2 * rect.width,
          y: rect.top + (1 - c[1] / c[3]) / 2 * rect.height, depth: c[2] / c[3]};
}

var gd = document.getElementById("plot");
var syncing = false;
render().then(function () {
  // plotly's 3-D click fires while the button is down (also when a drag to rotate starts), so
  // a pick counts only when the button comes up where it went down.
  var down = null, pending = null, lastUp = null;
  function apply(pick) { pending = null; select(pick.side, S[pick.side].labels[pick.v], pick.v); }
  gd.addEventListener("pointerdown", function (e) {
    down = [e.clientX, e.clientY]; pending = null; lastUp = null; }, true);
  window.addEventListener("pointerup", function (e) {
    var still = down && Math.hypot(e.clientX - down[0], e.clientY - down[1]) < 5;
    down = null;
    if (still && pending) apply(pending); else lastUp = still ? Date.now() : null;
  }, true);
  gd.on("plotly_click", function (ev) {
    var pt = ev && ev.points && ev.points[0];
    if (!pt) return;
    var side = pt.curveNumber === 0 ? "source" : pt.curveNumber === 2 ? "target" : null;
    if (!side) return;
    var v = pt.pointNumber;
    if (typeof v !== "number" || !(v >= 0 && v < S[side].n)) v = nearestVertex(side, pt.x, pt.y, pt.z);
    document.body.setAttribute("data-softmaps-pick", side + ":" + v);
    var pick = {side: side, v: v};
    // Leave plotly's event handler before redrawing (a redraw inside it recurses).
    if (down) pending = pick;  // wait for the button to come up
    else if (lastUp && Date.now() - lastUp < 500) { lastUp = null; setTimeout(function () { apply(pick); }, 0); }
  });
  gd.on("plotly_relayout", function (ev) {
    if (syncing || !document.getElementById("link").checked) return;
    var upd = {};
    if (ev["scene.camera"]) upd["scene2.camera"] = ev["scene.camera"];
    else if (ev["scene2.camera"]) upd["scene.camera"] = ev["scene2.camera"];
    else return;
    syncing = true;
    Plotly.relayout(gd, upd).then(function () { syncing = false; }, function () { syncing = false; });
  });
  document.body.setAttribute("data-softmaps-ready", "1");
});
document.getElementById("superpose").addEventListener("change", function (e) {
  setMode(e.target.checked ? "superpose" : "single"); });
document.getElementById("scale").addEventListener("change", function (e) {
  state.scale = e.target.value; render(); });
document.getElementById("boundaries").addEventListener("change", function (e) {
  showBoundaries = e.target.checked; render(); });
document.getElementById("clear").addEventListener("click", function () { clear(); });
window.softmaps = {select: function (side, p) { return select(side, p); }, clear: clear,
                   setMode: setMode, project: project, distribution: distribution, state: state};
})();
"""
