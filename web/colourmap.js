// Displacement colour map: a perceptually ordered ramp (the stops of the
// legend's CSS gradient in style.css, sampled from Google's Turbo) and a
// "nice" scale (1, 2 or 5 x 10^k mm) so the legend's numbers stay put
// while a press deepens.
const STOPS = [[0x30, 0x12, 0x3b], [0x46, 0x86, 0xfb], [0x1a, 0xe4, 0xb6], [0xa2, 0xfc, 0x3c],
  [0xfa, 0xbb, 0x39], [0xe4, 0x46, 0x0a], [0x7a, 0x04, 0x03]].map((c) => c.map((v) => v / 255));

// sRGB ramp colour for t in [0, 1], written into out[k..k+2] as linear RGB
// (the renderer outputs sRGB, and three.js vertex colours are linear).
export function rampInto(t, out, k) {
  const x = Math.min(Math.max(t, 0), 1) * (STOPS.length - 1);
  const i = Math.min(Math.floor(x), STOPS.length - 2);
  const f = x - i;
  for (let c = 0; c < 3; c++) {
    const s = STOPS[i][c] + f * (STOPS[i + 1][c] - STOPS[i][c]);
    out[k + c] = s <= 0.04045 ? s / 12.92 : Math.pow((s + 0.055) / 1.055, 2.4);
  }
}

// The smallest 1/2/5 x 10^k at or above x (x > 0).
export function niceCeil(x) {
  const e = Math.pow(10, Math.floor(Math.log10(x)));
  for (const m of [1, 2, 5, 10]) if (m * e >= x * (1 - 1e-9)) return m * e;
  return 10 * e;
}
