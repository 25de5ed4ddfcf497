// Two small line plots on 2D canvases: force over the last seconds, and
// force against depth for the current press. Axes carry their units.
const PAD = { l: 34, r: 6, t: 8, b: 18 };

function frame(ctx, w, h, xLabel, yLabel, xMax, yMax, xFmt, yFmt) {
  ctx.clearRect(0, 0, w, h);
  ctx.strokeStyle = '#3a4152';
  ctx.lineWidth = 1;
  ctx.strokeRect(PAD.l + 0.5, PAD.t + 0.5, w - PAD.l - PAD.r, h - PAD.t - PAD.b);
  ctx.fillStyle = '#9aa3b8';
  ctx.font = '10px system-ui, sans-serif';
  ctx.textAlign = 'right';
  ctx.fillText(yFmt(yMax), PAD.l - 3, PAD.t + 8);
  ctx.fillText('0', PAD.l - 3, h - PAD.b);
  ctx.save();
  ctx.translate(9, PAD.t + (h - PAD.t - PAD.b) / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.textAlign = 'center';
  ctx.fillText(yLabel, 0, 0);
  ctx.restore();
  ctx.textAlign = 'left';
  ctx.fillText(xLabel, PAD.l + 2, h - 4);
  ctx.textAlign = 'right';
  ctx.fillText(xFmt(xMax), w - PAD.r, h - 4);
}

function niceMax(v, floor) {
  const x = Math.max(v, floor);
  const e = Math.pow(10, Math.floor(Math.log10(x)));
  for (const m of [1, 2, 5, 10]) if (m * e >= x) return m * e;
  return 10 * e;
}

// points: [[x, y], ...]; x in [x0, x0 + span] for the time plot.
export function drawSeries(canvas, points, opts) {
  const ctx = canvas.getContext('2d');
  const w = canvas.width, h = canvas.height;
  let yMax = 0, xMaxData = 0;
  for (const [x, y] of points) { if (y > yMax) yMax = y; if (x > xMaxData) xMaxData = x; }
  yMax = niceMax(yMax, opts.yFloor);
  const xMax = opts.xSpan !== undefined ? opts.xSpan : niceMax(xMaxData, opts.xFloor);
  const x0 = opts.x0 || 0;
  frame(ctx, w, h, opts.xLabel, opts.yLabel, xMax, yMax, opts.xFmt, opts.yFmt);
  if (opts.marker !== undefined && opts.marker !== null) {
    const ym = h - PAD.b - (Math.min(opts.marker, yMax) / yMax) * (h - PAD.t - PAD.b);
    ctx.strokeStyle = '#c9a34a';
    ctx.setLineDash([3, 3]);
    ctx.beginPath(); ctx.moveTo(PAD.l, ym); ctx.lineTo(w - PAD.r, ym); ctx.stroke();
    ctx.setLineDash([]);
  }
  if (!points.length) return { xMax, yMax };
  ctx.strokeStyle = opts.colour || '#ffb347';
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  points.forEach(([x, y], i) => {
    const px = PAD.l + ((x - x0) / xMax) * (w - PAD.l - PAD.r);
    const py = h - PAD.b - (y / yMax) * (h - PAD.t - PAD.b);
    if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
  });
  ctx.stroke();
  return { xMax, yMax };
}
