"""The report's stylesheet, script and content policy (inlined into every page)."""

CSS = """
:root {
  color-scheme: light dark;
  --bg: #f7f8fa; --fg: #1c1f24; --muted: #5d6570; --card: #ffffff; --border: #dde1e7;
  --accent: #2463d6; --best: #e3edff;
}
@media (prefers-color-scheme: dark) {
  :root {
    --bg: #141619; --fg: #e5e8ec; --muted: #9aa3ae; --card: #1d2024; --border: #30353c;
    --accent: #82aaff; --best: #233453;
  }
}
* { box-sizing: border-box; }
body {
  margin: 0; background: var(--bg); color: var(--fg);
  font: 15px/1.55 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", sans-serif;
}
header { border-bottom: 1px solid var(--border); background: var(--card); }
header > div, main { max-width: 76rem; margin: 0 auto; padding: 0 1.5rem; }
header > div { padding-top: 1.6rem; padding-bottom: 1rem; }
h1 { margin: 0; font-size: 1.75rem; letter-spacing: -0.01em; }
.subtitle { margin: 0.3rem 0 0; color: var(--muted); }
nav { margin-top: 0.8rem; display: flex; flex-wrap: wrap; gap: 0.3rem 1.2rem; font-size: 0.9rem; }
nav a { color: var(--accent); text-decoration: none; }
nav a:hover { text-decoration: underline; }
main { padding-bottom: 3rem; }
section { margin-top: 2.2rem; }
h2 { font-size: 1.3rem; margin: 0 0 0.6rem; padding-bottom: 0.3rem; border-bottom: 1px solid var(--border); }
section > p { max-width: 52rem; }
figure {
  margin: 1rem 0; padding: 0.75rem; background: var(--card);
  border: 1px solid var(--border); border-radius: 8px;
}
figcaption { color: var(--muted); font-size: 0.9rem; margin-top: 0.5rem; }
figure img, figure video { display: block; max-width: 100%; height: auto; border-radius: 4px; }
.plot img { background: #ffffff; }
.strip { display: flex; gap: 0.5rem; overflow-x: auto; padding-bottom: 0.3rem; }
.strip > div { flex: none; text-align: center; font-size: 0.8rem; color: var(--muted); }
.strip img { height: var(--thumb-height); width: auto; max-width: none; }
.video-row { display: grid; gap: 0.75rem; grid-template-columns: repeat(auto-fit, minmax(14rem, 1fr)); }
.video-row > div { font-size: 0.85rem; color: var(--muted); text-align: center; }
.video-row video { width: 100%; margin-bottom: 0.25rem; }
.video-row video:not([controls]) { cursor: pointer; }
.table-wrap { overflow-x: auto; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; }
th, td { padding: 0.35rem 0.8rem; text-align: right; border-bottom: 1px solid var(--border); }
th { border-bottom-width: 2px; }
th:first-child, td:first-child { text-align: left; }
td.best { font-weight: 700; background: var(--best); }
iframe { display: block; width: 100%; border: 0; border-radius: 4px; background: #000000; }
"""

# A row's first video has the controls; the others follow its play/pause/seek/rate, loop
# with it (modulo their own length) and are nudged back when they drift.
JS = """
document.querySelectorAll('.video-row').forEach((row) => {
  const [lead, ...rest] = row.querySelectorAll('video');
  const align = (tolerance) => rest.forEach((v) => {
    const t = v.duration ? lead.currentTime % v.duration : lead.currentTime;
    if (Math.abs(v.currentTime - t) > tolerance) v.currentTime = t;
  });
  lead.addEventListener('play', () => {
    align(0.001);
    rest.forEach((v) => v.play().catch(() => {}));
  });
  lead.addEventListener('pause', () => { rest.forEach((v) => v.pause()); align(0.001); });
  lead.addEventListener('seeked', () => align(0.001));
  lead.addEventListener('timeupdate', () => align(0.1));
  lead.addEventListener('ratechange', () => rest.forEach((v) => { v.playbackRate = lead.playbackRate; }));
  rest.forEach((v) => v.addEventListener('click', () => (lead.paused ? lead.play() : lead.pause())));
});
"""

# Nothing may come from the network: every source is data: or blob:. An embedded viewer
# (Html item in an iframe srcdoc inherits this policy) may still use inline scripts,
# WebAssembly, workers from blob: URLs and fetch() of data:/blob: URLs.
CONTENT_SECURITY_POLICY = "; ".join([
    "default-src 'none'",
    "script-src 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' data: blob:",
    "style-src 'unsafe-inline' data: blob:",
    "img-src data: blob:",
    "media-src data: blob:",
    "font-src data:",
    "connect-src data: blob:",
    "worker-src data: blob:",
    "frame-src data: blob: about:",
])
