// The learned model's result beside the oracle's: after ranking or planning with one world model, the latest
// result of the other one on the same problem stays on the minimap, dashed, so a person sees where the model's plan
// and a perfect model's plan part. The same problem: the same kind, world, start, goal and horizon under the same
// constraints (preset and forbidden zones); a plan made under other constraints answers another question.
import { tracePath } from "./ranking.js";

const PROBLEM = ["kind", "world", "start", "goal", "horizon", "preset", "forbidden", "forbidden_circles"];
const problem = (r) => JSON.stringify(PROBLEM.map((k) => r[k] ?? null));
const samePlace = (a, b) => problem(a) === problem(b);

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
