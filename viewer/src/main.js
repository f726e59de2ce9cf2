/**
 * `dyna view` page: plays per-frame Gaussian avatars (`.dstream` files) with Spark.
 *
 * Why Spark (@sparkjsdev/spark, MIT, on three.js WebGLRenderer): a splat set is a
 * `PackedSplats` — one Uint32Array of 16 bytes per splat (RGBA8 | float16 centre |
 * octahedral quaternion 8-8-8 | 8-bit log-scales over a settable range). Rewriting that
 * array and bumping `needsUpdate` + `mesh.updateVersion()` re-uploads one texture
 * (640 KB for 40k splats) and Spark re-sorts on its worker, so per-frame centres,
 * rotations and scales cost one memcpy-sized upload. The stream stores rotations and
 * scales in exactly Spark's bytes, so a frame is decoded with integer copies plus a
 * float16 conversion of the centres. The renderer accumulates in `ExtSplats` (float32
 * centres, float16 log-scales) so the world transform adds no second quantisation.
 *
 * Config comes from `<script id="dyna-config" type="application/json">`; streams and the
 * texture video are fetched (server) or embedded as base64 blocks (`--static-html`). A
 * progress bar over the 3D pane counts their bytes: while a static page is still parsed
 * (an inline `dynaProgress` call after each block), while a served page fetches them;
 * it hides once the first frame is drawn. Camera presets keep their direction and field of
 * view and are framed here, for this viewport, on the box of every frame of every sequence.
 * Tests drive the page through `window.viewer` and wait for `window.viewerReady`.
 */
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { PackedSplats, SparkRenderer, SplatMesh, toHalf } from "@sparkjsdev/spark";

const MAGIC = "DYNSTRM1";
const TEX_WIDTH = 2048; // PackedSplats capacity is a multiple of its texture width
const BBOX_BYTES = 24;

/** Parse a `.dstream` ArrayBuffer into typed-array views (no copies). */
function parseStream(buffer) {
  const bytes = new Uint8Array(buffer);
  if (new TextDecoder().decode(bytes.subarray(0, 8)) !== MAGIC) {
    throw new Error("not a dyna stream");
  }
  const length = new DataView(buffer).getUint32(8, true);
  const header = JSON.parse(new TextDecoder().decode(bytes.subarray(12, 12 + length)));
  const n = header.count;
  let offset = 12 + length;
  let staticRgba = null;
  if (!header.dynamic_rgba) {
    staticRgba = new Uint32Array(buffer, offset, n);
    offset += 4 * n;
  }
  const frame = (i) => {
    const base = offset + i * header.frame_bytes;
    return {
      box: new Float32Array(buffer, base, 6),
      centres: new Uint16Array(buffer, base + BBOX_BYTES, 3 * n),
      rotScale: new Uint8Array(buffer, base + BBOX_BYTES + 6 * n, 6 * n),
      rgba: staticRgba ?? new Uint32Array(buffer, base + BBOX_BYTES + 12 * n, n),
    };
  };
  return { header, count: n, numFrames: header.frames.length, frame };
}

/** One sequence shown as one SplatMesh whose packed array is rewritten per frame. */
class SplatSequence {
  constructor(stream) {
    this.stream = stream;
    const n = stream.count;
    const capacity = Math.ceil(n / TEX_WIDTH) * TEX_WIDTH;
    this.packed = new Uint32Array(4 * capacity);
    this.local = new Float32Array(3 * n);
    this.half = typeof Float16Array === "function" ? new Float16Array(3 * n) : null;
    const [lnMin, lnMax] = stream.header.ln_scale_range;
    // SplatMesh overwrites its PackedSplats' encoding with its own option: pass it to both.
    const splatEncoding = { rgbMin: 0, rgbMax: 1, lnScaleMin: lnMin, lnScaleMax: lnMax };
    this.splats = new PackedSplats({ packedArray: this.packed, numSplats: n, splatEncoding });
    this.mesh = new SplatMesh({ packedSplats: this.splats, splatEncoding });
    this.shown = -1;
  }

  /** Write frame `i` into the packed array (centres around the frame's box centre). */
  show(i) {
    if (i === this.shown) return;
    const { box, centres, rotScale, rgba } = this.stream.frame(i);
    const n = this.stream.count;
    const origin = [0, 1, 2].map((k) => 0.5 * (box[k] + box[k + 3]));
    const step = [0, 1, 2].map((k) => (box[k + 3] - box[k]) / 65535);
    const offset = [0, 1, 2].map((k) => box[k] - origin[k]);
    const local = this.local;
    for (let j = 0; j < 3 * n; j += 3) {
      local[j] = offset[0] + centres[j] * step[0];
      local[j + 1] = offset[1] + centres[j + 1] * step[1];
      local[j + 2] = offset[2] + centres[j + 2] * step[2];
    }
    const h = this.halfBits(local);
    const p = this.packed;
    for (let s = 0, j = 0, b = 0; s < n; s++, j += 3, b += 6) {
      const o = 4 * s;
      p[o] = rgba[s];
      p[o + 1] = h[j] | (h[j + 1] << 16);
      p[o + 2] = h[j + 2] | (rotScale[b] << 16) | (rotScale[b + 1] << 24);
      p[o + 3] = rotScale[b + 3] | (rotScale[b + 4] << 8) | (rotScale[b + 5] << 16) | (rotScale[b + 2] << 24);
    }
    this.mesh.position.set(origin[0], origin[1], origin[2]);
    this.splats.needsUpdate = true;
    this.mesh.updateVersion();
    this.shown = i;
  }

  /** float32 values → uint16 float16 bit patterns (bulk via Float16Array when present). */
  halfBits(values) {
    if (this.half) {
      this.half.set(values);
      return new Uint16Array(this.half.buffer);
    }
    const bits = new Uint16Array(values.length);
    for (let k = 0; k < values.length; k++) bits[k] = toHalf(values[k]);
    return bits;
  }
}

function base64Bytes(text) {
  if (Uint8Array.fromBase64) return Uint8Array.fromBase64(text.trim());
  const raw = atob(text.trim());
  const out = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length; i++) out[i] = raw.charCodeAt(i);
  return out;
}

/** Resolves after the browser painted a frame (so a label set before it shows). */
const afterPaint = () => new Promise((resolve) => requestAnimationFrame(() => setTimeout(resolve)));

/**
 * Bytes of one stream or the texture video (`source.bytes` long): embedded as base64
 * blocks of `embed.block_bytes` bytes (static HTML; each decodes on its own) or fetched,
 * calling `onBytes(n)` as each n bytes arrive.
 */
async function loadBytes(source, onBytes) {
  if (source.embed) {
    const { id, blocks, block_bytes: blockBytes } = source.embed;
    const out = new Uint8Array(source.bytes);
    for (let k = 0; k < blocks; k++) {
      out.set(base64Bytes(document.getElementById(`${id}-${k}`).textContent), k * blockBytes);
    }
    return out.buffer;
  }
  const response = await fetch(source.url);
  if (!response.ok) throw new Error(`${source.url}: HTTP ${response.status}`);
  const chunks = [];
  const reader = response.body.getReader();
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    chunks.push(value);
    onBytes(value.length);
  }
  return new Blob(chunks).arrayBuffer();
}

/**
 * The loading overlay over the 3D pane (`#loading`: a `<progress>` bar of the bytes of
 * streams and video, and a label). Static HTML: the page's inline `dynaProgress` has
 * filled it while the embedded blocks were parsed. Served: it counts the bytes fetched.
 * Then it names the last steps and hides once the first frame is drawn.
 */
class Progress {
  constructor(total) {
    this.total = total;
    this.done = 0;
    this.bar = document.getElementById("progress");
    this.label = document.getElementById("progress-text");
    this.bar.max = Math.max(total, 1);
  }

  add(bytes) {
    this.done += bytes;
    this.bar.value = Math.min(this.done, this.total);
    this.label.textContent = `loading ${(this.done / 1e6).toFixed(1)} / ${(this.total / 1e6).toFixed(1)} MB`;
  }

  /** A step after the bytes are in: the label says what runs (shown before it runs). */
  async step(text) {
    this.label.textContent = text;
    await afterPaint();
  }

  finish() {
    document.getElementById("loading").hidden = true;
  }

  fail(message) {
    this.label.textContent = message;
  }
}

/**
 * Distance from the box's centre, along the view direction `dir` (unit, towards the
 * scene), at which every corner of `box` lies inside a perspective view of vertical fov
 * `fovDeg` and `aspect`, with `margin` (a fraction of the half-size) free on each side.
 */
function fitDistance(box, dir, up, fovDeg, aspect, margin = 0.12) {
  const right = new THREE.Vector3().crossVectors(dir, up).normalize();
  const trueUp = new THREE.Vector3().crossVectors(right, dir);
  const ty = Math.tan(THREE.MathUtils.degToRad(fovDeg) / 2) * (1 - margin);
  const tx = ty * aspect;
  const centre = box.getCenter(new THREE.Vector3());
  let distance = 0;
  const d = new THREE.Vector3();
  for (let c = 0; c < 8; c++) {
    d.set(c & 1 ? box.max.x : box.min.x, c & 2 ? box.max.y : box.min.y, c & 4 ? box.max.z : box.min.z)
      .sub(centre);
    const depth = d.dot(dir); // ahead of the centre: seen from farther away
    distance = Math.max(distance, Math.abs(d.dot(right)) / tx - depth, Math.abs(d.dot(trueUp)) / ty - depth,
      0.05 - depth);
  }
  return distance;
}

const nextFrame = () => new Promise((resolve) => requestAnimationFrame(resolve));

class Viewer {
  constructor(config) {
    this.config = config;
    this.fps = config.fps;
    this.playing = false;
    this.speed = 1;
    this.loop = true;
    this.time = 0;
    this.frame = 0;
    this.sequences = {};
    this.active = null;
    this.frameTimes = [];
    this.el = (id) => document.getElementById(id);
  }

  async start() {
    const t0 = performance.now();
    const { sequences, video } = this.config;
    const sources = video ? [...sequences, video] : sequences;
    this.progress = new Progress(this.config.bytes);
    if (sequences[0].embed) await this.progress.step("decoding the embedded data");
    const buffers = await Promise.all(sources.map((s) => loadBytes(s, (n) => this.progress.add(n))));
    await this.progress.step("preparing the first frame");
    this.initScene();
    sequences.forEach((s, k) => {
      const seq = new SplatSequence(parseStream(buffers[k]));
      seq.mesh.visible = false;
      this.scene.add(seq.mesh);
      this.sequences[s.name] = seq;
    });
    this.numFrames = Math.min(...Object.values(this.sequences).map((q) => q.stream.numFrames));
    this.frameIds = Object.values(this.sequences)[0].stream.header.frames;
    this.bounds = sequenceBounds(Object.values(this.sequences));
    this.setActive(sequences[0].name);
    this.initControls();
    this.initVideo(video ? buffers[sequences.length] : null);
    this.applyView(this.config.views[0]);
    this.renderer.setAnimationLoop((now) => this.tick(now));
    await this.settle();
    this.loadMs = performance.now() - t0;
    this.progress.finish();
    this.el("status").textContent = `${this.active.stream.count.toLocaleString()} Gaussians · ${this.numFrames} frames`;
    this.playing = this.config.autoplay !== false;
    this.updateButtons();
  }

  initScene() {
    const canvas = this.el("view");
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(this.config.background ?? "#000000");
    this.spark = new SparkRenderer({ renderer: this.renderer, accumExtSplats: true, minSortIntervalMs: 0 });
    this.scene.add(this.spark);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
    this.resize();
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
  }

  resize() {
    const box = this.el("view").parentElement.getBoundingClientRect();
    const w = Math.max(1, Math.floor(box.width));
    const h = Math.max(1, Math.floor(box.height));
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    if (this.view) this.applyView(this.view); // a preset not moved since is framed anew
  }

  /**
   * Look along the preset's direction at the centre of the whole sequence's box, from the
   * distance at which the box fits this viewport (its aspect: the pane beside the texture
   * video), so every preset shows the body in every frame, whatever the window's shape.
   */
  applyView(view) {
    const up = new THREE.Vector3().fromArray(view.up).normalize();
    if (!this.orbit || !this.camera.up.equals(up)) this.newOrbit(up);
    const dir = new THREE.Vector3().fromArray(view.target).sub(new THREE.Vector3().fromArray(view.position))
      .normalize();
    const centre = this.bounds.getCenter(new THREE.Vector3());
    const distance = fitDistance(this.bounds, dir, up, view.fov, this.camera.aspect);
    this.camera.fov = view.fov;
    this.camera.near = Math.max(0.01 * distance, 1e-3);
    this.camera.far = 100 * distance + 10;
    this.camera.updateProjectionMatrix();
    this.camera.position.copy(centre).addScaledVector(dir, -distance);
    this.orbit.target.copy(centre);
    this.orbit.update();
    this.view = view;
  }

  /** OrbitControls orbit about `camera.up` as it was when they were made: remake them per up. */
  newOrbit(up) {
    this.orbit?.dispose();
    this.camera.up.copy(up);
    this.orbit = new OrbitControls(this.camera, this.el("view"));
    this.orbit.enableDamping = false;
    this.orbit.addEventListener("start", () => { this.view = null; });
  }

  /** Move the camera `factor` times closer to what it orbits (2: twice as large). */
  zoom(factor) {
    const offset = this.camera.position.clone().sub(this.orbit.target).divideScalar(factor);
    this.camera.position.copy(this.orbit.target).add(offset);
    this.orbit.update();
    this.view = null;
  }

  initControls() {
    const play = this.el("play");
    play.onclick = () => { this.playing = !this.playing; this.updateButtons(); };
    const scrub = this.el("scrub");
    scrub.max = String(this.numFrames - 1);
    scrub.oninput = () => { this.playing = false; this.seek(Number(scrub.value)); this.updateButtons(); };
    this.el("speed").onchange = (e) => { this.speed = Number(e.target.value); };
    this.el("loop").onchange = (e) => { this.loop = e.target.checked; };
    const views = this.el("views");
    this.config.views.forEach((v, k) => views.add(new Option(v.name, String(k))));
    views.onchange = () => this.applyView(this.config.views[Number(views.value)]);
    const compare = this.el("compare");
    const names = this.config.sequences.map((s) => s.name);
    compare.hidden = names.length < 2;
    compare.onclick = () => {
      const next = names[(names.indexOf(this.activeName) + 1) % names.length];
      this.setActive(next);
    };
    window.addEventListener("keydown", (e) => {
      if (e.code === "Space") { e.preventDefault(); play.click(); }
      if (e.key === "ArrowRight") { this.playing = false; this.seek((this.frame + 1) % this.numFrames); }
      if (e.key === "ArrowLeft") { this.playing = false; this.seek((this.frame + this.numFrames - 1) % this.numFrames); }
      if (e.key === "c" && !compare.hidden) compare.click();
    });
  }

  /** Show the texture video of `bytes` beside the avatar (none: the avatar takes the page). */
  initVideo(bytes) {
    this.el("side").hidden = !bytes;
    if (!bytes) return;
    // A blob URL is seekable without HTTP range requests and is loaded before playback.
    this.video = this.el("texture");
    this.video.src = URL.createObjectURL(new Blob([bytes], { type: "video/mp4" }));
    this.resize(); // the pane got narrower
  }

  setActive(name) {
    for (const [key, seq] of Object.entries(this.sequences)) seq.mesh.visible = key === name;
    this.activeName = name;
    this.active = this.sequences[name];
    this.active.show(this.frame);
    const label = this.config.sequences.find((s) => s.name === name).label;
    this.el("showing").textContent = label;
    const other = this.config.sequences.find((s) => s.name !== name);
    this.el("compare").textContent = other ? `show ${other.label}` : "";
  }

  seek(i) {
    this.frame = i;
    this.time = i / this.fps;
    this.active.show(i);
    this.el("scrub").value = String(i);
    this.el("frame").textContent = `frame ${this.frameIds[i]} (${i + 1}/${this.numFrames})`;
    if (this.video && this.video.readyState >= 1) this.video.currentTime = (i + 0.5) / this.fps;
  }

  tick(now) {
    const dt = this.lastTick === undefined ? 0 : (now - this.lastTick) / 1000;
    this.lastTick = now;
    if (this.playing) {
      this.time += dt * this.speed;
      let i = Math.floor(this.time * this.fps);
      if (i >= this.numFrames) {
        if (this.loop) {
          this.time %= this.numFrames / this.fps;
          i = Math.floor(this.time * this.fps) % this.numFrames;
        } else {
          i = this.numFrames - 1;
          this.playing = false;
          this.updateButtons();
        }
      }
      if (i !== this.frame) {
        const t = performance.now();
        this.seek(i);
        this.frameTimes.push(performance.now() - t);
        this.time = Math.max(this.time, i / this.fps);
      }
    }
    this.renderer.render(this.scene, this.camera);
  }

  updateButtons() {
    this.el("play").textContent = this.playing ? "pause" : "play";
  }

  /** Resolve once Spark has generated and sorted what is shown now. */
  async settle() {
    for (let k = 0; k < 600; k++) {
      await nextFrame();
      if (k >= 2 && !this.spark.sorting && !this.spark.sortDirty) {
        await nextFrame();
        return;
      }
    }
  }
}

/** THREE.Box3 of every frame's box (of the Gaussians' centres) of every sequence. */
function sequenceBounds(sequences) {
  const bounds = new THREE.Box3();
  for (const seq of sequences) {
    for (let i = 0; i < seq.stream.numFrames; i++) {
      const box = seq.stream.frame(i).box;
      bounds.expandByPoint(new THREE.Vector3(box[0], box[1], box[2]));
      bounds.expandByPoint(new THREE.Vector3(box[3], box[4], box[5]));
    }
  }
  return bounds;
}

function publicApi(viewer) {
  return {
    numFrames: () => viewer.numFrames,
    sequences: () => Object.keys(viewer.sequences),
    frame: () => viewer.frame,
    loadMs: () => viewer.loadMs,
    async setFrame(i) {
      viewer.playing = false;
      viewer.updateButtons();
      viewer.seek(i);
      await viewer.settle();
    },
    async show(name) {
      viewer.setActive(name);
      await viewer.settle();
    },
    /** Pause, move the camera `factor` times closer; resolves once drawn. */
    async zoom(factor) {
      viewer.playing = false;
      viewer.updateButtons();
      viewer.zoom(factor);
      await viewer.settle();
    },
    /** Pause, apply camera preset `index` (of `views`); resolves once drawn. */
    async setView(index) {
      viewer.playing = false;
      viewer.updateButtons();
      viewer.el("views").value = String(index);
      viewer.applyView(viewer.config.views[index]);
      await viewer.settle();
    },
    play(speed = 1) { viewer.speed = speed; viewer.playing = true; viewer.frameTimes = []; viewer.updateButtons(); },
    pause() { viewer.playing = false; viewer.updateButtons(); },
    /** Median ms to decode + upload one frame, over the frames played since `play`. */
    decodeMs: () => median(viewer.frameTimes),
    framesPlayed: () => viewer.frameTimes.length,
    rendererInfo() {
      const gl = viewer.renderer.getContext();
      const ext = gl.getExtension("WEBGL_debug_renderer_info");
      return {
        renderer: gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER),
        webgl2: typeof WebGL2RenderingContext !== "undefined" && gl instanceof WebGL2RenderingContext,
      };
    },
    /** Median ms between animation frames while paused: one Spark draw of the scene. */
    async drawMs(count) {
      viewer.playing = false;
      viewer.updateButtons();
      await viewer.settle();
      const times = [];
      let last = performance.now();
      for (let k = 0; k < count; k++) {
        await nextFrame();
        const now = performance.now();
        times.push(now - last);
        last = now;
      }
      return median(times);
    },
    /** Median wall ms per frame of `count` new frames: decode, upload, sort, draw. */
    async timeFrames(count) {
      viewer.playing = false;
      viewer.updateButtons();
      const times = [];
      for (let k = 0; k < count; k++) {
        const t = performance.now();
        viewer.seek(k % viewer.numFrames);
        await viewer.settle();
        times.push(performance.now() - t);
      }
      return median(times);
    },
  };
}

function median(values) {
  if (!values.length) return null;
  const sorted = [...values].sort((a, b) => a - b);
  return sorted[Math.floor(sorted.length / 2)];
}

async function main() {
  const config = JSON.parse(document.getElementById("dyna-config").textContent);
  const viewer = new Viewer(config);
  window.viewer = publicApi(viewer);
  try {
    await viewer.start();
    window.viewerReady = true;
  } catch (err) {
    document.getElementById("status").textContent = `error: ${err.message}`;
    viewer.progress?.fail(`error: ${err.message}`);
    window.viewerError = String(err.stack || err);
    throw err;
  }
}

main();
