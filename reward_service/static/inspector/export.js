// The overlay animation as a GIF, encoded in the page by the vendored gifenc (no CDN, no server
// round trip): each frame is what the viewer shows (frame + map overlay at the chosen opacity and
// scale) above a band naming the frame, its target and its focal reward.

import { GIFEncoder, applyPalette, quantize } from "/inspector/vendor/gifenc.esm.js";

export const LABEL_PX = 28; // the caption band under each frame
const FRAME_DELAY_MS = 250; // 4 frames/s, the rate video files are sampled at

// count: frames; width, height: the overlay's size; drawFrame(context, i) draws frame i's
// overlay at (0, 0); caption(i) is its text; synthetic adds the warning to every caption.
// Returns the GIF's bytes.
export async function overlayGif({ count, width, height, drawFrame, caption, synthetic, onProgress }) {
  const canvas = document.createElement("canvas");
  canvas.width = width;
  canvas.height = height + LABEL_PX;
  const context = canvas.getContext("2d", { willReadFrequently: true });
  const gif = GIFEncoder();
  for (let i = 0; i < count; i++) {
    context.fillStyle = "#000";
    context.fillRect(0, 0, canvas.width, canvas.height);
    drawFrame(context, i);
    context.fillStyle = synthetic ? "#c00" : "#222";
    context.fillRect(0, height, width, LABEL_PX);
    context.fillStyle = "#fff";
    context.font = "bold 14px system-ui, sans-serif";
    context.textBaseline = "middle";
    const text = caption(i) + (synthetic ? "  ·  SYNTHETIC WEIGHTS: not a real reward" : "");
    context.fillText(text, 8, height + LABEL_PX / 2, width - 16);
    const { data } = context.getImageData(0, 0, canvas.width, canvas.height);
    const palette = quantize(data, 256);
    gif.writeFrame(applyPalette(data, palette), canvas.width, canvas.height, {
      palette,
      delay: FRAME_DELAY_MS,
    });
    if (onProgress) onProgress(i + 1, count);
    await new Promise((resolve) => setTimeout(resolve, 0)); // keep the page responsive
  }
  gif.finish();
  return gif.bytes();
}
