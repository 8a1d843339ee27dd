// Frames from a NumPy .npz (np.savez or np.savez_compressed) or .npy file: uint8 [T, H, W, 3],
// row-major. A .npz is a zip archive of .npy files; its "frames" array is used, or its only one.

async function inflateRaw(bytes) {
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate-raw"));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}

// name → bytes of every member, read through the zip's central directory.
async function unzip(buffer) {
  const view = new DataView(buffer);
  let end = -1;
  for (let i = buffer.byteLength - 22; i >= Math.max(0, buffer.byteLength - 65557); i--) {
    if (view.getUint32(i, true) === 0x06054b50) {
      end = i;
      break;
    }
  }
  if (end < 0) throw new Error("not a zip archive (.npz)");
  const count = view.getUint16(end + 10, true);
  let entry = view.getUint32(end + 16, true);
  const members = new Map();
  for (let k = 0; k < count; k++) {
    if (view.getUint32(entry, true) !== 0x02014b50) throw new Error("corrupt .npz directory");
    const method = view.getUint16(entry + 10, true);
    const compressedSize = view.getUint32(entry + 20, true);
    const nameLength = view.getUint16(entry + 28, true);
    const extraLength = view.getUint16(entry + 30, true);
    const commentLength = view.getUint16(entry + 32, true);
    const local = view.getUint32(entry + 42, true);
    const name = new TextDecoder().decode(new Uint8Array(buffer, entry + 46, nameLength));
    const localName = view.getUint16(local + 26, true);
    const localExtra = view.getUint16(local + 28, true);
    const start = local + 30 + localName + localExtra;
    const data = new Uint8Array(buffer, start, compressedSize);
    if (method === 0) members.set(name, data);
    else if (method === 8) members.set(name, await inflateRaw(data));
    else throw new Error(`${name}: unsupported zip compression ${method}`);
    entry += 46 + nameLength + extraLength + commentLength;
  }
  return members;
}

// {shape, data} of a uint8 .npy; anything else is refused with what it is.
function parseNpy(bytes) {
  if (bytes[0] !== 0x93 || String.fromCharCode(...bytes.subarray(1, 6)) !== "NUMPY") {
    throw new Error("not a .npy array");
  }
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const major = bytes[6];
  const headerLength = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const offset = major === 1 ? 10 : 12;
  const header = new TextDecoder().decode(bytes.subarray(offset, offset + headerLength));
  const descr = /'descr':\s*'([^']+)'/.exec(header);
  const fortran = /'fortran_order':\s*(True|False)/.exec(header);
  const shape = /'shape':\s*\(([^)]*)\)/.exec(header);
  if (!descr || !shape || !fortran) throw new Error("unreadable .npy header");
  const dims = shape[1].split(",").map((d) => d.trim()).filter(Boolean).map(Number);
  if (!["|u1", "u1", "<u1"].includes(descr[1]) || fortran[1] === "True" || dims.length !== 4 ||
      dims[3] !== 3) {
    throw new Error(`frames must be uint8 [T, H, W, 3] (C order), got ${descr[1]} [${dims}]`);
  }
  return { shape: dims, data: bytes.subarray(offset + headerLength) };
}

// RGB ImageData per frame (at most maxFrames).
export async function npzImages(file, maxFrames) {
  const buffer = await file.arrayBuffer();
  let array;
  if (file.name.toLowerCase().endsWith(".npy")) {
    array = parseNpy(new Uint8Array(buffer));
  } else {
    const members = await unzip(buffer);
    const names = [...members.keys()];
    const name = members.has("frames.npy") ? "frames.npy" : names.length === 1 ? names[0] : null;
    if (!name) throw new Error(`${file.name}: name the frames array "frames" (has ${names})`);
    array = parseNpy(members.get(name));
  }
  const [count, height, width] = array.shape;
  const images = [];
  for (let t = 0; t < Math.min(count, maxFrames); t++) {
    const rgba = new Uint8ClampedArray(height * width * 4);
    const frame = array.data.subarray(t * height * width * 3, (t + 1) * height * width * 3);
    for (let p = 0, q = 0; p < frame.length; p += 3, q += 4) {
      rgba[q] = frame[p];
      rgba[q + 1] = frame[p + 1];
      rgba[q + 2] = frame[p + 2];
      rgba[q + 3] = 255;
    }
    images.push(new ImageData(rgba, width, height));
  }
  return images;
}
