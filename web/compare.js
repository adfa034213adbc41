// The learned model's result beside the oracle's: after ranking or planning with one world model, the latest
// result of the other one on the same problem (start, goal, kind) stays on the minimap, dashed, so a person sees
// where the model's plan and a perfect model's plan part.
import { tracePath } from "./ranking.js";

const samePlace = (a, b) => JSON.stringify([a.kind, a.start, a.goal]) === JSON.stringify([b.kind, b.start, b.goal]);

// The result worth keeping beside ``latest``: the one it replaces or the one kept before, when either came from
// the other world model on the same problem; else none.
export function otherWorldModel(latest, replaced, kept) {
  return [replaced, kept].find((r) => r && r.world_model !== latest.world_model && samePlace(r, latest)) || null;
}

// What a result proposes: the CEM plan itself, or the best-ranked sample.
function proposedPoses(result) {
  return result.plan ? result.plan.poses : result.candidates[result.best].poses;
}

export function comparisonLine(other) {
  if (!other) return "";
  const [x, y] = proposedPoses(other).at(-1);
  const metres = Math.hypot(x - other.goal[0], y - other.goal[1]);
  return (
    ` · the ${other.world_model === "oracle" ? "oracle's" : "model's"} ${other.kind === "plan" ? "plan" : "best"} ` +
    `(dashed) ends ${metres.toFixed(2)} m from the goal`
  );
}

// toPx(x, y) -> [px, py] places a world point.
export function drawOther(g, other, toPx) {
  g.strokeStyle = other.world_model === "oracle" ? "#0ea5e9" : "#334155";
  g.lineWidth = 3;
  g.setLineDash([6, 4]);
  tracePath(g, other.start, proposedPoses(other), toPx);
  g.setLineDash([]);
}
