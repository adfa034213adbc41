// What every panel of the page shares: its element lookup, its one state object and its status line.
export const $ = (id) => document.getElementById(id);

// The page's view of the server: the workspace it edits, what it shows of it, and the jobs it waits for.
export const state = {
  ws: null, // the workspace id
  wsState: null, // the workspace as the server last answered it
  rollout: null, // the rollout on the strips
  frame: 0,
  map: null, // the world map (or, for a mapless dataset start, its bounds only)
  hires: null, // the map's image at a higher resolution, which the plan view crops
  path: null, // the drawn path as the server resampled it
  drive: null, // the live drive: its pose and trail since its start, on the minimap
  jobId: null, // the rollout, replay or A/B job the Cancel button cancels
  plan: null, // the ranking or CEM result on the minimap and in the table
  selected: null, // its selected candidate
  other: null, // the other world model's result on the same problem
  es: null, // the workspace's event stream
  ready: null, // the model host's readiness
  pushed: null, // the settings this page last sent (JSON), so that an unchanged knob is not sent again
  card: null, // the hosted model's card
  switchingTo: null, // the model a switch under way is loading
  limits: null, // every numeric field's bounds (GET /api/options)
  pendingFrame: 0, // the frame a session opened from a URL shows once its rollout arrives
  expected: 0, // predictions in the running rollout, for its progress bar
  planJob: null, // the planning job this page started: its id and the click's time
  planSeq: 0, // the workspace event that delivered the plan on show
  drag: null, // a minimap tool being dragged
  datasets: {}, // the configured datasets by name
  dsTraj: null, // the trajectory of a dataset start
  dsMapless: false, // a dataset start with no map: the minimap shows its recorded poses
  ab: null, // the A/B result on show
  nav: null, // the navigation on show: its route, the poses driven, the bumps, the subgoal
  navJob: null, // the navigation job the Cancel button cancels
};

export function toast(msg, isErr) {
  const el = $("rollout-info");
  el.textContent = msg;
  el.className = isErr ? "err" : "muted";
}

// Show a value set through the API even when the menu does not list it (else it would read back as "").
export function selectValue(id, value) {
  const el = $(id),
    v = String(value);
  if (![...el.options].some((o) => o.value === v)) el.add(new Option(v, v));
  el.value = v;
}

// A field being typed in, or holding a refused value with its message, keeps what the user wrote.
export function setField(id, value) {
  const el = $(id);
  if (el !== document.activeElement && !el.classList.contains("invalid")) el.value = value;
}

// A film strip: one image per URL, titled by its step; ``onClick(i)``, when given, is what a click on frame i does.
export function fillStrip(id, urls, onClick = null) {
  $(id).replaceChildren(
    ...(urls || []).map((u, i) => {
      const img = Object.assign(new Image(), { src: u, title: `step ${i + 1}` });
      img.dataset.i = i;
      if (onClick) img.addEventListener("click", () => onClick(i));
      return img;
    }),
  );
}
