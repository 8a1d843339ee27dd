// The episode inspector: frames in, per-frame focal maps and rewards out, over the public /v1 API
// only (what any client can do, this page does). No framework, no build step, no CDN.

import { drawCurve } from "/inspector/charts.js";
import { INFERNO } from "/inspector/colormap.js";
import { overlayGif } from "/inspector/export.js";
import { npzImages } from "/inspector/npz.js";

const CELL_PX = 32; // one patch on the canvas
const FRAMES_PER_REQUEST = 32;
const WINDOWS_PER_REQUEST = 16;
const VIDEO_WINDOW = 16; // COPL's MineCLIP reward window
const VIDEO_FPS = 4; // frames sampled from a video file
const MAX_FRAMES = 512;
// Below this highest probability the absolute 0–1 scale shows almost no colour (untrained
// weights peak near 0.05): the page then starts in auto scale, and says so.
const AUTO_SCALE_BELOW = 0.2;

const $ = (id) => document.getElementById(id);
const state = {
  apiKey: sessionStorage.getItem("reward-service-api-key"),
  model: null,
  frames: [], // {name, key: "png"|"jpeg", base64, bitmap}
  results: [], // {reward, target, map, embedding, top_words: {words, indices, probs}}
  mineclip: [], // number|null per frame
  request: null, // what the results were computed for (exported with them)
  current: 0,
};

// ------------------------------------------------------------------------------------- API

let keyWaiters = [];

function askForKey() {
  $("api-key-form").hidden = false;
  $("api-key-input").focus();
  return new Promise((resolve) => keyWaiters.push(resolve));
}

$("api-key-form").addEventListener("submit", (event) => {
  event.preventDefault();
  state.apiKey = $("api-key-input").value.trim();
  sessionStorage.setItem("reward-service-api-key", state.apiKey);
  $("api-key-form").hidden = true;
  const waiters = keyWaiters;
  keyWaiters = [];
  waiters.forEach((resolve) => resolve());
});

async function api(path, body) {
  for (;;) {
    const headers = { Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    if (state.apiKey) headers.Authorization = `Bearer ${state.apiKey}`;
    const response = await fetch(path, {
      method: body === undefined ? "GET" : "POST",
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    if (response.status === 401) {
      await askForKey();
      continue;
    }
    const payload = await response.json().catch(() => ({}));
    if (!response.ok) {
      const message = payload.error ? payload.error.message : response.statusText;
      throw new Error(`${path}: ${response.status} ${message}`);
    }
    return payload;
  }
}

function setStatus(text, isError = false) {
  $("status").textContent = text;
  $("status").classList.toggle("error", isError);
}

// ---------------------------------------------------------------------------------- frames

function toBase64(buffer) {
  const bytes = new Uint8Array(buffer);
  let text = "";
  for (let i = 0; i < bytes.length; i += 0x8000) {
    text += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  }
  return btoa(text);
}

async function canvasFrame(canvas, name) {
  const blob = await new Promise((resolve) => canvas.toBlob(resolve, "image/png"));
  const base64 = toBase64(await blob.arrayBuffer());
  return { name, key: "png", base64, bitmap: await createImageBitmap(blob) };
}

async function imageFrames(file) {
  const key = file.type === "image/jpeg" ? "jpeg" : "png";
  const base64 = toBase64(await file.arrayBuffer());
  return [{ name: file.name, key, base64, bitmap: await createImageBitmap(file) }];
}

// Animated GIFs: every frame, through the browser's own decoder (WebCodecs' ImageDecoder).
async function gifFrames(file) {
  if (typeof ImageDecoder === "undefined") return imageFrames(file); // first frame only
  const decoder = new ImageDecoder({ data: file.stream(), type: "image/gif" });
  await decoder.tracks.ready;
  const count = Math.min(decoder.tracks.selectedTrack.frameCount, MAX_FRAMES);
  const out = [];
  for (let i = 0; i < count; i++) {
    const { image } = await decoder.decode({ frameIndex: i });
    const canvas = document.createElement("canvas");
    canvas.width = image.displayWidth;
    canvas.height = image.displayHeight;
    canvas.getContext("2d").drawImage(image, 0, 0);
    image.close();
    out.push(await canvasFrame(canvas, `${file.name}#${i}`));
  }
  return out;
}

async function arrayFrames(file) {
  const out = [];
  const images = await npzImages(file, MAX_FRAMES);
  for (const [i, image] of images.entries()) {
    const canvas = document.createElement("canvas");
    canvas.width = image.width;
    canvas.height = image.height;
    canvas.getContext("2d").putImageData(image, 0, 0);
    out.push(await canvasFrame(canvas, `${file.name}[${i}]`));
  }
  return out;
}

// Videos: sampled at VIDEO_FPS by seeking a <video> element (whatever codecs the browser has).
async function videoFrames(file) {
  const video = document.createElement("video");
  video.muted = true;
  video.src = URL.createObjectURL(file);
  await new Promise((resolve, reject) => {
    video.onloadeddata = resolve;
    video.onerror = () => reject(new Error(`this browser cannot decode ${file.name}`));
  });
  const canvas = document.createElement("canvas");
  canvas.width = video.videoWidth;
  canvas.height = video.videoHeight;
  const out = [];
  for (let t = 0; t < video.duration && out.length < MAX_FRAMES; t += 1 / VIDEO_FPS) {
    video.currentTime = t;
    await new Promise((resolve) => (video.onseeked = resolve));
    canvas.getContext("2d").drawImage(video, 0, 0);
    out.push(await canvasFrame(canvas, `${file.name}@${t.toFixed(2)}s`));
  }
  URL.revokeObjectURL(video.src);
  return out;
}

async function loadFiles(files) {
  const sorted = [...files].sort((a, b) => a.name.localeCompare(b.name, undefined, { numeric: true }));
  setStatus(`reading ${sorted.length} file(s)…`);
  const frames = [];
  try {
    for (const file of sorted) {
      if (file.type === "image/gif") frames.push(...(await gifFrames(file)));
      else if (file.type.startsWith("video/")) frames.push(...(await videoFrames(file)));
      else if (/\.(npz|npy)$/i.test(file.name)) frames.push(...(await arrayFrames(file)));
      else if (file.type === "image/png" || file.type === "image/jpeg") {
        frames.push(...(await imageFrames(file)));
      } else throw new Error(`${file.name}: not a PNG, JPEG, GIF, video, .npz or .npy file`);
    }
  } catch (error) {
    setStatus(error.message, true);
    return;
  }
  state.frames = frames.slice(0, MAX_FRAMES);
  state.results = [];
  state.mineclip = [];
  state.current = 0;
  $("scrubber").max = String(Math.max(0, state.frames.length - 1));
  $("scrubber").value = "0";
  $("scrubber").disabled = state.frames.length === 0;
  $("score-button").disabled = state.frames.length === 0;
  setStatus(`${state.frames.length} frame(s) loaded; press "Score episode"`);
  render();
}

$("frames-input").addEventListener("change", (event) => loadFiles(event.target.files));
const dropZone = $("drop-zone");
dropZone.addEventListener("dragover", (event) => {
  event.preventDefault();
  dropZone.classList.add("over");
});
dropZone.addEventListener("dragleave", () => dropZone.classList.remove("over"));
dropZone.addEventListener("drop", (event) => {
  event.preventDefault();
  dropZone.classList.remove("over");
  loadFiles(event.dataTransfer.files);
});

// ---------------------------------------------------------------------------- the task

let resolveTimer = null;

async function showResolution() {
  const instruction = $("instruction").value.trim();
  const box = $("resolved");
  box.classList.remove("not-centric");
  if (!instruction || $("target").value.trim()) {
    box.textContent = $("target").value.trim() ? `target: ${$("target").value.trim()} (given)` : "";
    return;
  }
  try {
    const answer = await api("/v1/targets", { instruction });
    if (answer.object_centric) {
      box.textContent = `target: ${answer.target} (object-centric, via ${answer.source})`;
    } else {
      box.textContent = "not object-centric: no focal reward for this instruction";
      box.classList.add("not-centric");
    }
  } catch (error) {
    box.textContent = error.message;
  }
}

for (const id of ["instruction", "target"]) {
  $(id).addEventListener("input", () => {
    clearTimeout(resolveTimer);
    resolveTimer = setTimeout(showResolution, 300);
  });
}

function optionalNumber(id) {
  const text = $(id).value.trim();
  return text === "" ? null : Number(text);
}

function task() {
  const target = $("target").value.trim();
  const instruction = $("instruction").value.trim();
  if (!target && !instruction) throw new Error("type an instruction or a target first");
  const extra = $("extra-words").value.split(",").map((w) => w.trim()).filter(Boolean);
  return {
    ...(target ? { target } : { instruction }),
    options: {
      kernel: $("kernel").value,
      argmax_mask: $("argmax").checked,
      binarize: optionalNumber("binarize"),
      denoise: optionalNumber("denoise"),
      extra_words: extra,
      return_maps: true,
      return_embeddings: true,
      top_words: Number($("top-words").value) || 0,
    },
  };
}

// ------------------------------------------------------------------------------ scoring

// Frames split into requests within the limits /v1/model advertises (frames, pixels, body
// bytes), so a long or high-resolution episode is not refused with a 413.
function requestChunks(frames) {
  const limits = (state.model && state.model.limits) || {};
  const maxFrames = Math.min(FRAMES_PER_REQUEST, limits.max_frames_per_request || Infinity);
  const maxPixels = limits.max_request_pixels || Infinity;
  const maxChars = (limits.max_body_bytes || Infinity) * 0.9 - 4096; // JSON around the frames
  const chunks = [];
  let chunk = [];
  let pixels = 0;
  let chars = 0;
  for (const frame of frames) {
    const framePixels = frame.bitmap.width * frame.bitmap.height;
    const frameChars = frame.base64.length + 16;
    if (chunk.length && (chunk.length >= maxFrames || pixels + framePixels > maxPixels ||
        chars + frameChars > maxChars)) {
      chunks.push(chunk);
      chunk = [];
      pixels = 0;
      chars = 0;
    }
    chunk.push(frame);
    pixels += framePixels;
    chars += frameChars;
  }
  if (chunk.length) chunks.push(chunk);
  return chunks;
}

async function scoreEpisode() {
  let request;
  try {
    request = task();
  } catch (error) {
    setStatus(error.message, true);
    return;
  }
  $("score-button").disabled = true;
  const results = [];
  try {
    let done = 0;
    for (const chunk of requestChunks(state.frames)) {
      setStatus(`scoring frames ${done + 1}–${done + chunk.length} of ${state.frames.length}…`);
      done += chunk.length;
      const frames = chunk.map((frame) => ({ [frame.key]: frame.base64 }));
      const answer = await api("/v1/rewards", { ...request, frames });
      results.push(...answer.results);
    }
    state.results = results;
    state.request = request;
    chooseScale(results);
    state.mineclip = state.frames.map(() => null);
    render();
    if (hasVideoReward()) {
      setStatus("computing the MineCLIP video reward…");
      state.mineclip = await videoRewards(request.instruction || request.target, results);
    }
    setStatus(`scored ${results.length} frame(s) for target "${results[0].target}"`);
  } catch (error) {
    setStatus(error.message, true);
  } finally {
    $("score-button").disabled = false;
    render();
  }
}

// Only the MineCLIP backend serves /v1/mineclip-rewards (an OpenCLIP one answers 422).
function hasVideoReward() {
  return !state.model || state.model.backend === "mineclip";
}

// The video reward of frame i is MineCLIP's over the window ending at i; windows shorter than
// 16 frames are padded in front with the black-frame embedding, as COPL does.
async function videoRewards(prompt, results) {
  const pad = state.model && state.model.pad_embedding;
  const embeddings = results.map((r) => r.embedding);
  const windows = embeddings.map((_, i) => {
    const window = embeddings.slice(Math.max(0, i - VIDEO_WINDOW + 1), i + 1);
    while (pad && window.length < VIDEO_WINDOW) window.unshift(pad);
    return window;
  });
  const rewards = new Array(windows.length).fill(null);
  // without a pad embedding windows differ in length: one request per length
  const groups = new Map();
  windows.forEach((window, i) => {
    if (!groups.has(window.length)) groups.set(window.length, []);
    groups.get(window.length).push(i);
  });
  for (const indices of groups.values()) {
    for (let start = 0; start < indices.length; start += WINDOWS_PER_REQUEST) {
      const part = indices.slice(start, start + WINDOWS_PER_REQUEST);
      const answer = await api("/v1/mineclip-rewards", {
        prompt,
        embeddings: part.map((i) => windows[i]),
      });
      part.forEach((i, k) => (rewards[i] = answer.rewards[k]));
    }
  }
  return rewards;
}

$("score-button").addEventListener("click", scoreEpisode);

// Faint maps in absolute scale look like no overlay at all: switch to auto unless the user
// picked a scale, and name the peak either way.
let scaleChosen = false;
$("scale").addEventListener("input", () => {
  scaleChosen = true;
  $("scale-note").textContent = "";
});

function chooseScale(results) {
  const peak = Math.max(...results.map((r) => Math.max(...r.map.flat())));
  const note = $("scale-note");
  note.textContent = "";
  if (peak >= AUTO_SCALE_BELOW) return;
  if (!scaleChosen) {
    $("scale").value = "auto";
    note.textContent = `The maps' highest probability is ${peak.toFixed(3)}: shown in auto scale ` +
      "(each map's own min–max) so their shape is visible; pick absolute to compare frames.";
  } else if ($("scale").value === "absolute") {
    note.textContent = `The maps' highest probability is ${peak.toFixed(3)}: in absolute scale ` +
      "they are nearly transparent; pick auto to see their shape.";
  }
}

// ------------------------------------------------------------------------------ drawing

function mapRange(map) {
  if ($("scale").value === "absolute") return [0, 1];
  const values = map.flat();
  return [Math.min(...values), Math.max(...values)];
}

function colour(unit) {
  const [r, g, b] = INFERNO[Math.round(Math.min(1, Math.max(0, unit)) * 255)];
  return `rgb(${r},${g},${b})`;
}

function tick(value) {
  return value === 0 || value === 1 ? String(value) : value.toPrecision(2);
}

function drawColorbar(low, high) {
  const bar = $("colorbar");
  const context = bar.getContext("2d");
  for (let y = 0; y < bar.height; y++) {
    context.fillStyle = colour(1 - y / (bar.height - 1));
    context.fillRect(0, y, bar.width, 1);
  }
  const auto = $("scale").value === "auto";
  $("colorbar-high").textContent = tick(high);
  $("colorbar-low").textContent = (auto ? "auto " : "") + tick(low);
}

function viewSize() {
  const [rows, cols] = state.model ? state.model.grid : [10, 16];
  return [cols * CELL_PX, rows * CELL_PX];
}

// Frame `index` with its map overlaid (the chosen opacity and scale), at (0, 0) of `context`;
// returns the colour range used. The viewer and the GIF export both draw with it.
function drawOverlay(context, index) {
  const [width, height] = viewSize();
  const frame = state.frames[index];
  const result = state.results[index];
  if (frame) context.drawImage(frame.bitmap, 0, 0, width, height);
  let [low, high] = [0, 1];
  if (result && result.map) {
    [low, high] = mapRange(result.map);
    const span = high - low > 1e-12 ? high - low : 1;
    context.globalAlpha = Number($("opacity").value);
    result.map.forEach((row, r) =>
      row.forEach((p, c) => {
        context.fillStyle = colour((p - low) / span);
        context.fillRect(c * CELL_PX, r * CELL_PX, CELL_PX, CELL_PX);
      }),
    );
    context.globalAlpha = 1;
  }
  return [low, high];
}

function render() {
  const view = $("view");
  [view.width, view.height] = viewSize();
  $("colorbar").height = view.height;
  const context = view.getContext("2d");
  context.fillStyle = "#000";
  context.fillRect(0, 0, view.width, view.height);
  const frame = state.frames[state.current];
  const result = state.results[state.current];
  view.dataset.frame = String(state.current);
  const [low, high] = drawOverlay(context, state.current);
  drawColorbar(low, high);
  $("frame-label").textContent = frame
    ? `${state.current + 1} / ${state.frames.length}: ${frame.name}` +
      (result ? ` — focal reward ${result.reward.toFixed(4)}` : "")
    : "no frames";
  const count = state.results.length ? state.frames.length : 0;
  drawCurve($("focal-curve"), state.results.slice(0, count).map((r) => r.reward), state.current);
  drawCurve($("mineclip-curve"), state.mineclip.slice(0, count), state.current);
  const done = state.results.length > 0;
  $("export-csv").disabled = !done;
  $("export-json").disabled = !done;
  $("export-gif").disabled = !done;
  document.body.dataset.scored = String(done);
  showHovered();
}

$("scrubber").addEventListener("input", (event) => {
  state.current = Number(event.target.value);
  render();
});
for (const id of ["opacity", "scale"]) $(id).addEventListener("input", render);

// The patch under the mouse, kept so scrubbing updates its reading for the new frame.
let hovered = null;

// The patch's most likely words (options.top_words), from the same softmax as the map.
function patchWords(result, row, col) {
  const top = result.top_words;
  if (!top) return [];
  return top.indices[row][col].map((i, k) => [top.words[i], top.probs[row][col][k]]);
}

function showTooltip(result, row, col) {
  const tooltip = $("patch-tooltip");
  const words = patchWords(result, row, col);
  if (!words.length) {
    tooltip.hidden = true;
    return;
  }
  const title = document.createElement("div");
  title.className = "title";
  title.textContent = `patch (${row}, ${col}): top ${words.length} words`;
  const list = document.createElement("ol");
  for (const [word, p] of words) {
    const item = document.createElement("li");
    item.dataset.word = word;
    item.dataset.prob = String(p);
    item.classList.toggle("target", word === result.target);
    const name = document.createElement("span");
    name.textContent = word;
    const value = document.createElement("span");
    value.textContent = p.toFixed(4);
    item.append(name, value);
    list.append(item);
  }
  tooltip.replaceChildren(title, list);
  tooltip.dataset.frame = String(state.current);
  tooltip.hidden = false;
  placeTooltip(tooltip, row, col, result.map.length, result.map[0].length);
}

// Beside the hovered patch, never over it: right, left, below or above, the first that fits in
// the viewer (CSS pixels of the canvas), else right of it. Measured at (0, 0) first: at its
// previous place near an edge the box would be squeezed and measure narrower than it is.
function placeTooltip(tooltip, row, col, rows, cols) {
  const view = $("view");
  const [cellX, cellY] = [view.clientWidth / cols, view.clientHeight / rows];
  tooltip.style.left = "0px";
  tooltip.style.top = "0px";
  const [width, height] = [tooltip.offsetWidth, tooltip.offsetHeight];
  const gap = 8;
  const top = Math.max(0, Math.min(row * cellY, view.clientHeight - height));
  const left = Math.max(0, Math.min(col * cellX, view.clientWidth - width));
  const places = [
    [(col + 1) * cellX + gap, top],
    [col * cellX - width - gap, top],
    [left, (row + 1) * cellY + gap],
    [left, row * cellY - height - gap],
  ];
  const fits = ([x, y]) =>
    x >= 0 && y >= 0 && x + width <= view.clientWidth && y + height <= view.clientHeight;
  const [x, y] = places.find(fits) || places[0];
  tooltip.style.left = `${x}px`;
  tooltip.style.top = `${y}px`;
}

function showHovered() {
  const result = state.results[state.current];
  if (!hovered || !result || !result.map) {
    $("patch-tooltip").hidden = true;
    return;
  }
  const [row, col] = hovered;
  const p = result.map[row][col];
  $("hover-info").textContent = `patch (${row}, ${col}): p(${result.target}) = ${p.toFixed(4)}`;
  showTooltip(result, row, col);
}

$("view").addEventListener("mousemove", (event) => {
  const result = state.results[state.current];
  if (!result || !result.map) return;
  const bounds = event.target.getBoundingClientRect();
  const col = Math.floor(((event.clientX - bounds.left) / bounds.width) * result.map[0].length);
  const row = Math.floor(((event.clientY - bounds.top) / bounds.height) * result.map.length);
  if (row < 0 || col < 0 || row >= result.map.length || col >= result.map[0].length) return;
  hovered = [row, col];
  showHovered();
});
$("view").addEventListener("mouseleave", () => ($("patch-tooltip").hidden = true));

// ------------------------------------------------------------------------------ exports

function perFrame() {
  return state.results.map((r, i) => ({
    frame: i,
    name: state.frames[i].name,
    target: r.target,
    focal_reward: r.reward,
    mineclip_reward: state.mineclip[i],
    max_prob: Math.max(...r.map.flat()),
  }));
}

function download(name, type, content) {
  const link = document.createElement("a");
  link.href = URL.createObjectURL(new Blob([content], { type }));
  link.download = name;
  link.click();
  setTimeout(() => URL.revokeObjectURL(link.href), 1000);
}

$("export-csv").addEventListener("click", () => {
  const rows = perFrame();
  // A text cell starting like a formula (=, +, -, @, tab, CR: a file named "=cmd|..." or a
  // target) gets a leading ' so a spreadsheet shows it as text; numbers stay numbers.
  const text = (v) => (/^[=+\-@\t\r]/.test(v) ? `'${v}` : v);
  const quote = (v) =>
    typeof v === "string" ? `"${text(v).replaceAll('"', '""')}"` : v === null ? "" : v;
  const header = Object.keys(rows[0]);
  const lines = [header.join(","), ...rows.map((row) => header.map((k) => quote(row[k])).join(","))];
  download("rewards.csv", "text/csv", lines.join("\n") + "\n");
});

$("export-json").addEventListener("click", () => {
  const model = state.model || {};
  const report = {
    model: { name: model.name, fingerprint: model.fingerprint, weights: model.weights,
      synthetic: model.synthetic },
    request: state.request,
    frames: perFrame(),
  };
  download("rewards.json", "application/json", JSON.stringify(report, null, 2));
});

$("export-gif").addEventListener("click", async () => {
  const button = $("export-gif");
  button.disabled = true;
  const [width, height] = viewSize();
  try {
    const bytes = await overlayGif({
      count: state.results.length,
      width,
      height,
      drawFrame: drawOverlay,
      caption: (i) => {
        const r = state.results[i];
        return `${i + 1}/${state.results.length} ${state.frames[i].name} · ${r.target} · focal reward ${r.reward.toFixed(4)}`;
      },
      synthetic: Boolean(state.model && state.model.synthetic),
      onProgress: (done, total) => setStatus(`encoding the GIF: frame ${done} of ${total}…`),
    });
    download("overlay.gif", "image/gif", bytes);
    setStatus(`exported overlay.gif (${state.results.length} frames)`);
  } catch (error) {
    setStatus(`GIF export failed: ${error.message}`, true);
  } finally {
    button.disabled = state.results.length === 0;
  }
});

// ------------------------------------------------------------------------------ start

async function start() {
  try {
    state.model = await api("/v1/model");
  } catch (error) {
    $("model-info").textContent = error.message;
    return;
  }
  const m = state.model;
  $("model-info").textContent = `${m.name} · weights ${m.weights} · ${m.device}/${m.dtype} · grid ${m.grid.join("×")}`;
  $("synthetic-banner").hidden = !m.synthetic;
  if (!hasVideoReward()) {
    $("mineclip-note").textContent = `${m.name} has no video reward (MineCLIP has): this curve stays empty.`;
  }
  await readOptionBounds();
  document.body.dataset.ready = "true";
  render();
}

// The top-words bound is the contract's (openapi.json), not a second copy of it in this page.
async function readOptionBounds() {
  try {
    const spec = await api("/openapi.json");
    const bound = spec.components.schemas.RewardOptionsModel.properties.top_words.maximum;
    if (Number.isInteger(bound)) $("top-words").max = String(bound);
  } catch (error) {
    console.warn("no option bounds from /openapi.json:", error.message); // the server still checks
  }
}

render();
start();
