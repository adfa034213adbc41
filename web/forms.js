// Numeric fields checked against the limits the server publishes (GET /api/options: the request schemas'
// bounds, tightened by the server's caps). A value is parsed strictly (1e9 is not 1, "" is not the last
// value); a wrong one is named beside its field in words, and nothing is sent while one is wrong.
let LIMITS = {};

export class FormError extends Error {}

export function setLimits(limits) {
  LIMITS = limits;
  document.querySelectorAll("input[data-limit]").forEach((el) => {
    const l = LIMITS[el.dataset.limit];
    if (!l) return;
    el.min = l.minimum;
    el.max = l.maximum;
    el.step = l.integer ? "1" : "any";
    el.title = limitText(l);
    el.addEventListener("input", () => {
      try {
        readField(el);
      } catch (e) {
        /* shown beside the field */
      }
    });
  });
}

export function limitText(l) {
  return `${l.label} must be ${l.integer ? "a whole number" : "a number"} from ${l.minimum} to ${l.maximum}`;
}

function note(el, message) {
  let span = el.parentElement.querySelector(`.field-msg[data-for="${el.id}"]`);
  if (!span) {
    span = document.createElement("span");
    span.className = "field-msg err";
    span.dataset.for = el.id;
    el.insertAdjacentElement("afterend", span);
  }
  span.textContent = message;
  span.hidden = !message;
  el.classList.toggle("invalid", !!message);
  el.setAttribute("aria-invalid", message ? "true" : "false");
}

const WHOLE = /^[+-]?\d+$/,
  DECIMAL = /^[+-]?(\d+\.?\d*|\.\d+)$/;

// The field's number (null for an empty optional field), or a FormError whose message is beside the field.
export function readField(el, { optional = false } = {}) {
  const l = LIMITS[el.dataset.limit],
    text = el.value.trim();
  const fail = (why) => {
    const m = `${limitText(l)}${why ? ` (${why})` : ""}.`;
    note(el, m);
    throw new FormError(m);
  };
  if (el.validity && el.validity.badInput) fail("this is not a number");
  if (text === "") {
    if (optional) {
      note(el, "");
      return null;
    }
    fail("the field is empty");
  }
  if (!(l.integer ? WHOLE : DECIMAL).test(text)) fail(`"${text}" is not written as one`);
  const v = Number(text);
  if (v < l.minimum || v > l.maximum) fail(`not ${text}`);
  note(el, "");
  return v;
}

// Read many fields at once: {key: element or [element, {optional}]} -> {key: value}; every wrong one is marked.
export function readFields(spec) {
  const out = {},
    wrong = [];
  Object.entries(spec).forEach(([key, f]) => {
    const [el, opts] = Array.isArray(f) ? f : [f, {}];
    try {
      out[key] = readField(el, opts);
    } catch (e) {
      if (e instanceof FormError) wrong.push(e.message);
      else throw e;
    }
  });
  if (wrong.length) throw new FormError(wrong.join(" "));
  return out;
}

// A 422 the server sent anyway (another client's limits, a race): its messages beside the fields they name.
export function showServerErrors(err) {
  const errors = (err.data && err.data.errors) || [];
  errors.forEach((e) => {
    const el = document.querySelector(`input[data-field="${e.loc[e.loc.length - 1]}"]`);
    if (el && LIMITS[el.dataset.limit]) note(el, `${limitText(LIMITS[el.dataset.limit])}.`);
  });
}
