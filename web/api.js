// The API client: JSON in and out, errors in words, and a request that the server refuses with 503 +
// Retry-After (the model still starting, the queue full) sent again by itself, for a bounded time, saying so.
export const MAX_WAIT_S = 900; // a compiled model can take minutes to start on a small CPU

export class ApiError extends Error {
  constructor(status, message, data) {
    super(`${status}: ${message}`);
    this.status = status;
    this.data = data;
  }
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function send(method, url, body, raw) {
  const opts = { method, headers: {} };
  if (body !== undefined) {
    if (raw) {
      opts.body = body;
    } else {
      opts.body = JSON.stringify(body);
      opts.headers["content-type"] = "application/json";
    }
  }
  const r = await fetch(url, opts);
  let data = null;
  try {
    data = await r.json();
  } catch (e) {
    data = null;
  }
  return { r, data };
}

// onWait(secondsLeft, detail) is told each second of a wait before a retry; without it a 503 is an error.
export async function api(method, url, body, { raw = false, onWait = null } = {}) {
  const started = performance.now();
  for (;;) {
    const { r, data } = await send(method, url, body, raw);
    if (r.ok || r.status === 202) return data;
    const detail = (data && data.detail) || r.statusText;
    const retry = parseInt(r.headers.get("retry-after") || "", 10);
    const waited = (performance.now() - started) / 1000;
    if (r.status === 503 && retry > 0 && onWait && waited + retry <= MAX_WAIT_S) {
      for (let left = retry; left > 0; left--) {
        onWait(left, detail);
        await sleep(1000);
      }
      continue;
    }
    throw new ApiError(r.status, detail + (r.status === 503 && retry > 0 ? ` (retry after ${retry} s)` : ""), data);
  }
}

// The model host's start-up (GET /api/ready: loading, warming_up, measuring, ready, failed, stopped): onChange
// is told every state until the model is ready and its compiled graphs are built (speeding_up 0; asked with
// probe=false: a 200 with its state while not, which a console does not show as an error).
export async function followReadiness(onChange) {
  let last = null;
  for (;;) {
    let state = null;
    try {
      state = (await send("GET", "/api/ready?probe=false")).data;
    } catch (e) {
      state = null;
    }
    if (state && state.phase) {
      if (!last || state.phase !== last.phase || state.message !== last.message) onChange(state);
      last = state;
      if ((state.ready && !state.speeding_up) || state.phase === "failed" || state.phase === "stopped") return state;
    }
    await sleep(state && state.ready ? 3000 : 1000); // ready, its graphs still compiling: a slower pace
  }
}
