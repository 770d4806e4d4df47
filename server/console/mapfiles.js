// Map files -> the contract's two wire forms, and the cells the page draws and casts rays on.
// The server has no route that returns a map's cells, so the page decodes what it uploads itself,
// with the server's semantics: map_server p = (255 - v) / 255 (v / 255 negated), obstacle when
// p > occupied_thresh, free below free_thresh, the image's top row at the largest y; OccupancyGrid
// data row 0 at origin.y, obstacle >= 50, -1 unknown.

import { OCC_FREE, OCC_HIT, OCC_UNKNOWN } from "./geometry.js";

/** Flat `key: value` lines of a ROS map YAML (numbers, strings, [a, b, c] lists). */
export function parseMapYaml(text) {
  const out = {};
  for (const raw of text.split(/\r?\n/)) {
    const line = raw.replace(/\s+#.*$/, "").trim();
    const m = /^([A-Za-z_][\w]*)\s*:\s*(.*)$/.exec(line);
    if (!m) continue;
    const value = m[2].trim();
    if (value.startsWith("[")) {
      out[m[1]] = value.replace(/[[\]]/g, "").split(",").map((v) => Number(v.trim()));
    } else if (value !== "" && !Number.isNaN(Number(value))) {
      out[m[1]] = Number(value);
    } else {
      out[m[1]] = value.replace(/^["']|["']$/g, "");
    }
  }
  return out;
}

/** Gray values 0..255 of a binary (P5) or plain (P2) PGM.  -> {width, height, gray: Float64Array} */
export function decodePgm(bytes) {
  let pos = 0;
  const token = () => {
    for (;;) {
      while (pos < bytes.length && /\s/.test(String.fromCharCode(bytes[pos]))) pos++;
      if (bytes[pos] !== 0x23) break; // '#': a comment to the end of the line
      while (pos < bytes.length && bytes[pos] !== 0x0a) pos++;
    }
    const start = pos;
    while (pos < bytes.length && !/\s/.test(String.fromCharCode(bytes[pos]))) pos++;
    return new TextDecoder().decode(bytes.subarray(start, pos));
  };
  const magic = token();
  if (magic !== "P5" && magic !== "P2") throw new Error(`not a PGM image (magic ${JSON.stringify(magic)})`);
  const width = Number(token()), height = Number(token()), maxval = Number(token());
  if (!(width > 0 && height > 0 && maxval > 0 && maxval < 65536)) throw new Error("bad PGM header");
  const n = width * height, gray = new Float64Array(n), scale = 255 / maxval;
  if (magic === "P5") {
    pos += 1; // the single whitespace after maxval
    const wide = maxval > 255;
    if (bytes.length - pos < n * (wide ? 2 : 1)) throw new Error("PGM image data is truncated");
    for (let i = 0; i < n; i++) {
      gray[i] = (wide ? (bytes[pos + 2 * i] << 8) | bytes[pos + 2 * i + 1] : bytes[pos + i]) * scale;
    }
  } else {
    for (let i = 0; i < n; i++) gray[i] = Number(token()) * scale;
  }
  return { width, height, gray };
}

/** Gray values of any image the browser decodes (PNG): the mean of R, G, B, alpha ignored. */
export async function decodeImage(bytes) {
  const bitmap = await createImageBitmap(new Blob([bytes]), {
    premultiplyAlpha: "none",
    colorSpaceConversion: "none",
  });
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext("2d");
  ctx.drawImage(bitmap, 0, 0);
  const rgba = ctx.getImageData(0, 0, bitmap.width, bitmap.height).data;
  const gray = new Float64Array(bitmap.width * bitmap.height);
  for (let i = 0; i < gray.length; i++) gray[i] = (rgba[4 * i] + rgba[4 * i + 1] + rgba[4 * i + 2]) / 3;
  return { width: bitmap.width, height: bitmap.height, gray };
}

/** Cells (row 0 at the bottom) of a map_server image.  # (height * width) Uint8Array */
export function mapServerCells(image, fields) {
  const { width, height, gray } = image;
  const cells = new Uint8Array(width * height);
  for (let r = 0; r < height; r++) {
    const src = (height - 1 - r) * width; // the image's top row is the map's largest y
    for (let c = 0; c < width; c++) {
      const v = gray[src + c];
      const p = fields.negate ? v / 255 : (255 - v) / 255;
      cells[r * width + c] = p > fields.occupied_thresh ? OCC_HIT : p < fields.free_thresh ? OCC_FREE : OCC_UNKNOWN;
    }
  }
  return cells;
}

/** Cells of an OccupancyGrid's data (-1 unknown, 0..100, obstacle >= 50). */
export function gridCells(data) {
  const cells = new Uint8Array(data.length);
  for (let i = 0; i < data.length; i++) cells[i] = data[i] < 0 ? OCC_UNKNOWN : data[i] >= 50 ? OCC_HIT : OCC_FREE;
  return cells;
}

function base64Bytes(bytes) {
  let s = "";
  for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return btoa(s);
}

function bytesOfBase64(text) {
  const s = atob(text.replace(/\s+/g, ""));
  const bytes = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) bytes[i] = s.charCodeAt(i);
  return bytes;
}

function isPgm(bytes) {
  return bytes[0] === 0x50 && (bytes[1] === 0x35 || bytes[1] === 0x32); // "P5" / "P2"
}

/** Map_server image bytes + YAML fields -> {body (the wire form), cells, width, height}. */
export async function fromMapServer(bytes, fields) {
  const image = isPgm(bytes) ? decodePgm(bytes) : await decodeImage(bytes);
  const body = {
    image_base64: base64Bytes(bytes),
    resolution: fields.resolution,
    origin: fields.origin,
    negate: fields.negate ? 1 : 0,
    occupied_thresh: fields.occupied_thresh,
    free_thresh: fields.free_thresh,
  };
  return { body, cells: mapServerCells(image, fields), width: image.width, height: image.height };
}

/** An OccupancyGrid JSON (or a map_server JSON body) -> the same as fromMapServer. */
export async function fromJson(obj) {
  if (obj && typeof obj.image_base64 === "string") {
    const fields = { negate: 0, occupied_thresh: 0.65, free_thresh: 0.196, ...obj };
    return fromMapServer(bytesOfBase64(obj.image_base64), fields);
  }
  if (!obj || !Array.isArray(obj.data) || !(obj.width > 0) || !(obj.height > 0)) {
    throw new Error("the JSON is neither an OccupancyGrid (width, height, resolution, origin, data) nor a map_server body");
  }
  if (obj.data.length !== obj.width * obj.height) {
    throw new Error(`OccupancyGrid data has ${obj.data.length} values, width*height is ${obj.width * obj.height}`);
  }
  return { body: obj, cells: gridCells(obj.data), width: obj.width, height: obj.height };
}

/** The cells as an OccupancyGrid data list (to post a map again from the page's copy). */
export function cellsToGridData(cells) {
  return Array.from(cells, (c) => (c === OCC_HIT ? 100 : c === OCC_UNKNOWN ? -1 : 0));
}

/** Run-length text of the cells ("value*count,..."), so the page's map list fits localStorage. */
export function encodeCells(cells) {
  const runs = [];
  for (let i = 0; i < cells.length; ) {
    let j = i;
    while (j < cells.length && cells[j] === cells[i]) j++;
    runs.push(`${cells[i]}*${j - i}`);
    i = j;
  }
  return runs.join(",");
}

export function decodeCells(text, n) {
  const cells = new Uint8Array(n);
  let i = 0;
  for (const run of text.split(",")) {
    const [v, count] = run.split("*").map(Number);
    cells.fill(v, i, i + count);
    i += count;
  }
  if (i !== n) throw new Error(`stored map has ${i} cells, expected ${n}`);
  return cells;
}
