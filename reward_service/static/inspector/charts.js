// A reward curve as plain SVG: one point per frame, the current frame marked by a vertical line.

const SVG = "http://www.w3.org/2000/svg";
const WIDTH = 400;
const HEIGHT = 140;
const PAD = 12;

function element(name, attributes) {
  const node = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attributes)) node.setAttribute(key, String(value));
  return node;
}

// values: numbers (null for a frame without a value); current: the frame to mark.
export function drawCurve(svg, values, current) {
  svg.replaceChildren();
  const known = values.filter((v) => v !== null && Number.isFinite(v));
  if (known.length === 0) return;
  let low = Math.min(...known);
  let high = Math.max(...known);
  if (high - low < 1e-9) high = low + 1;
  const x = (i) => PAD + (values.length === 1 ? 0.5 : i / (values.length - 1)) * (WIDTH - 2 * PAD);
  const y = (v) => HEIGHT - PAD - ((v - low) / (high - low)) * (HEIGHT - 2 * PAD);
  const points = [];
  values.forEach((v, i) => {
    if (v === null || !Number.isFinite(v)) return;
    points.push(`${x(i).toFixed(2)},${y(v).toFixed(2)}`);
  });
  svg.append(element("polyline", { points: points.join(" ") }));
  values.forEach((v, i) => {
    if (v === null || !Number.isFinite(v)) return;
    const point = element("circle", { class: "point", cx: x(i), cy: y(v), r: 2 });
    point.dataset.frame = String(i);
    point.dataset.value = String(v);
    svg.append(point);
  });
  svg.append(element("line", { class: "marker", x1: x(current), x2: x(current), y1: 0, y2: HEIGHT }));
  const top = element("text", { x: 2, y: 10 });
  top.textContent = high.toPrecision(3);
  const bottom = element("text", { x: 2, y: HEIGHT - 2 });
  bottom.textContent = low.toPrecision(3);
  svg.append(top, bottom);
}
