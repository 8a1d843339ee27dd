// Frames from a NumPy .npz (np.savez or np.savez_compressed) or .npy file: uint8 [T, H, W, 3],
// row-major. A .npz is a zip archive of .npy files; its "frames" array is used, or its only one.
// Only that member is inflated, and only its header and first maxFrames frames, within
// MAX_ARRAY_BYTES (like `reward-service inspect`'s reader, tools/frame_arrays.py; smaller: a tab).

// Most bytes of frames read from one array file: a zip bomb (a few MB that inflate to GBs)
// must not take the tab's memory. 512 frames of 160×256 are 63 MB.
export const MAX_ARRAY_BYTES = 256 * 1024 * 1024;

// Compressed bytes fed to the inflater at a time: deflate inflates at most ~1032×, so one
// slice's output is a few MB however the member was made (a whole bomb in one chunk is GBs).
const INFLATE_SLICE = 4096;

// The first `needed(chunks, length)` bytes of a deflated member: fed slice by slice, read
// chunk by chunk and stopped (both sides cancelled) as soon as enough has arrived, so only
// what is read is ever held.
async function inflatePrefix(bytes, needed) {
  const inflater = new DecompressionStream("deflate-raw");
  const writer = inflater.writable.getWriter();
  const reader = inflater.readable.getReader();
  const feeding = (async () => {
    for (let at = 0; at < bytes.length; at += INFLATE_SLICE) {
      await writer.ready; // backpressure: the next slice only once its output was read
      writer.write(bytes.subarray(at, at + INFLATE_SLICE)).catch(() => {});
    }
    await writer.close();
  })().catch(() => {});
  const chunks = [];
  let length = 0;
  try {
    while (length < needed(chunks, length)) {
      const { done, value } = await reader.read();
      if (done) break;
      chunks.push(value);
      length += value.length;
    }
  } finally {
    await reader.cancel().catch(() => {});
    await feeding;
  }
  return concat(chunks);
}

// name → {method, data (still compressed)} of every member, from the zip's central directory.
function unzip(buffer) {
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
    const size = Math.min(compressedSize, buffer.byteLength - start);
    members.set(name, { method, data: new Uint8Array(buffer, start, size) });
    entry += 46 + nameLength + extraLength + commentLength;
  }
  return members;
}

// Bytes of a .npy (at its start) to read for its header and its first maxFrames frames:
// Infinity while the header has not arrived; past MAX_ARRAY_BYTES, refused with the shape.
function npyBytesNeeded(head, maxFrames) {
  if (head.length < 12) return Infinity;
  const view = new DataView(head.buffer, head.byteOffset, head.byteLength);
  const major = head[6];
  const headerLength = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const offset = major === 1 ? 10 : 12;
  if (head.length < offset + headerLength) return Infinity;
  const dims = npyHeader(head).shape;
  const frameBytes = dims.slice(1).reduce((a, b) => a * b, 1);
  const bytes = Math.min(dims[0], maxFrames) * frameBytes;
  if (bytes > MAX_ARRAY_BYTES) {
    throw new Error(
      `${Math.min(dims[0], maxFrames)} frames of [${dims.slice(1)}] are ${bytes} bytes; at ` +
      `most ${MAX_ARRAY_BYTES} are read from one file (a zip bomb? split the episode)`);
  }
  return offset + headerLength + bytes;
}

// One member's .npy bytes, at most its header and first maxFrames frames.
async function readMember(member, maxFrames) {
  if (member.method === 0) {
    npyBytesNeeded(member.data, maxFrames); // throws past the cap
    return member.data;
  }
  if (member.method !== 8) throw new Error(`unsupported zip compression ${member.method}`);
  let want = Infinity;
  return inflatePrefix(member.data, (chunks, length) => {
    if (want === Infinity && length) want = npyBytesNeeded(concat(chunks), maxFrames);
    return want;
  });
}

function concat(chunks) {
  const out = new Uint8Array(chunks.reduce((n, c) => n + c.length, 0));
  let at = 0;
  for (const chunk of chunks) {
    out.set(chunk, at);
    at += chunk.length;
  }
  return out;
}

// {shape, offset} of a uint8 [T, H, W, 3] .npy header (offset: where the data starts);
// anything else is refused with what it is.
function npyHeader(bytes) {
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
  return { shape: dims, offset: offset + headerLength };
}

// RGB ImageData per frame (at most maxFrames).
export async function npzImages(file, maxFrames) {
  const buffer = await file.arrayBuffer();
  let bytes;
  if (file.name.toLowerCase().endsWith(".npy")) {
    bytes = new Uint8Array(buffer);
    npyBytesNeeded(bytes, maxFrames); // throws past the cap
  } else {
    const members = unzip(buffer);
    const names = [...members.keys()];
    const name = members.has("frames.npy") ? "frames.npy" : names.length === 1 ? names[0] : null;
    if (!name) throw new Error(`${file.name}: name the frames array "frames" (has ${names})`);
    bytes = await readMember(members.get(name), maxFrames);
  }
  const { shape, offset } = npyHeader(bytes);
  const [count, height, width] = shape;
  const frameBytes = height * width * 3;
  const frames = Math.min(count, maxFrames);
  if (bytes.length < offset + frames * frameBytes) {
    throw new Error(`${file.name}: ends before its ${frames} frames (${bytes.length} bytes)`);
  }
  const images = [];
  for (let t = 0; t < frames; t++) {
    const rgba = new Uint8ClampedArray(height * width * 4);
    const frame = bytes.subarray(offset + t * frameBytes, offset + (t + 1) * frameBytes);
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
