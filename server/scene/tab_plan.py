"""The Plan tab: rank policy samples toward the goal, plan with CEM under a constraint preset, with the
learned model or the oracle (the true views), clear the forbidden zones, roll out a candidate; it draws the
planner's (``server.planning_host``) fans and populations and fills its energy plot and text from them."""
from __future__ import annotations

from typing import get_args

import numpy as np

from server.limits import request_limits
from server.schemas import PlanningWorldModel
from server.scene import draw
from server.scene.base import ViewBase

NO_PRESET = "none"
PLAN_HINT = "Set a goal (Click adds: goal), then rank or plan."
BLANK_ENERGIES = np.full((120, 300, 3), 255, np.uint8)
SELECTED_COLOUR = (245, 158, 11)   # the page's highlight (web/style.css, #f59e0b)


class PlanTab(ViewBase):
    def build_plan_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer
        # 32: the population and the pool the test-map Table 2 measured (docs/planning.md)
        sl_n = gui.add_slider("Policy samples", *request_limits(ex.settings)["planning_n"].bounds, 1, 32)
        # The workspace's constraint, which the page shows and sets too (a "preset" event), or the one its latest
        # ranking or plan used; the buttons below plan with the one shown.
        self.dd_preset = gui.add_dropdown("Constraint", [NO_PRESET], initial_value=NO_PRESET)

        @self.dd_preset.on_update
        @self.guarded
        def _(event) -> None:
            ex.set_preset(self.ws, self.chosen_preset())

        # Read by the buttons below, as the samples are: the oracle's plan shows where the model's plan parts
        # from a perfect model's.
        dd_world_model = gui.add_dropdown("World model", get_args(PlanningWorldModel), initial_value="model")

        def plan_button(label: str, kind: str) -> None:
            @gui.add_button(label).on_click
            @self.guarded
            def _(event) -> None:
                if ex.planner is None:
                    raise RuntimeError("Planning is not available in this build yet (nwm.planning is missing).")
                ex.planner.workspace_run(self.ws, kind, n=int(sl_n.value), preset=self.chosen_preset(),
                                         world_model=dd_world_model.value)
        plan_button("Rank samples toward goal", "rank")
        plan_button("Plan (CEM)", "plan")

        @gui.add_button("Clear forbidden zones").on_click
        @self.guarded
        def _(event) -> None:
            ex.set_forbidden(self.ws, [], [])

        num_cand = gui.add_number("Show candidate #", 0, min=0, max=255, step=1)

        @gui.add_button("Roll out candidate #").on_click
        @self.guarded
        def _(event) -> None:
            if ex.planner is None:
                raise RuntimeError("Planning is not available in this build yet.")
            ex.planner.rollout_candidate(self.ws, int(num_cand.value))

        # A rollout leaves the drawn path alone; this makes the candidate the path, when that is what is wanted.
        @gui.add_button("Use candidate # as the path").on_click
        @self.guarded
        def _(event) -> None:
            if ex.planner is None:
                raise RuntimeError("Planning is not available in this build yet.")
            ex.planner.candidate_as_path(self.ws, int(num_cand.value))

        self.img_energy = gui.add_image(BLANK_ENERGIES, label="energies")
        self.md_plan = gui.add_markdown(PLAN_HINT)
        self.navigation: dict | None = None   # the navigation drawn: its route, the poses driven, the bumps

    def preset_labels(self) -> dict[str, str]:
        """The planner's presets, name -> label (what the page's menu shows too)."""
        if self.explorer.planner is None:
            return {}
        return {p["name"]: p["label"] or p["name"] for p in self.explorer.planner.presets()}

    def chosen_preset(self) -> str | None:
        by_label = {label: name for name, label in self.preset_labels().items()}
        return by_label.get(self.dd_preset.value)   # NO_PRESET: None

    def sync_plan(self) -> None:
        """Offer the planner's presets by label (it may start after this view). The one shown is left as it is:
        a settings or map change says nothing of the constraint (``show_preset`` shows one)."""
        options = (NO_PRESET, *self.preset_labels().values())
        if len(options) > 1 and tuple(self.dd_preset.options) != options:
            self.dd_preset.options = options

    def show_preset(self, preset: str | None) -> None:
        """Show ``preset`` (a name; None: none) as the constraint, without making it the workspace's."""
        with self.synced():
            self.sync_plan()
            self.dd_preset.value = self.preset_labels().get(preset, NO_PRESET) if preset else NO_PRESET

    def clear_planning(self) -> None:
        """Forget the drawn fans and populations and their text: they belonged to the map before."""
        for name in ("/fan", "/fan_ends", "/fan_selected", "/plan", "/navigate"):
            self.client.scene.remove_by_name(name)
        self.img_energy.image = BLANK_ENERGIES
        self.md_plan.content = PLAN_HINT
        self.planning_drawn = False
        draw.set_rollout_aside(self.client.scene, False)

    # ------------------------------------------------------------------ navigation (the page's Navigate)
    def on_navigate_started(self, data: dict) -> None:
        self.client.scene.remove_by_name("/navigate")
        self.navigation = {"route": data["route"], "poses": [], "bumps": []}
        draw.draw_navigation(self.client.scene, data["route"], [], [])
        self.md_plan.content = (f"Navigating ({data['planner']}): a route of {len(data['route'])} goal images over "
                                f"{data['route_m']} m.")

    def on_navigate_step(self, data: dict) -> None:
        nav = self.navigation
        if nav is None:
            return
        nav["poses"] = (nav["poses"] or [data["at"]]) + data["executed"]
        nav["bumps"] += [p for p, hit in zip(data["executed"], data["collided"]) if hit]
        draw.draw_navigation(self.client.scene, nav["route"], nav["poses"], nav["bumps"])
        self.md_plan.content = (f"Navigating: plan {data['index'] + 1}, subgoal {data['subgoal']} of "
                                f"{len(nav['route']) - 1}, step {data['steps']}/{data['budget']}, "
                                f"{data['collisions']} collision(s).")

    def draw_planning(self, kind: str, data: dict) -> None:
        planner = self.explorer.planner
        if planner is None:
            return
        if kind == "candidate_selected":
            self.draw_selected(data)
        elif kind == "plan_progress":
            self.draw_population(data)
        else:
            self.client.scene.remove_by_name("/fan_selected")   # a new result: nothing of it is selected yet
            self.draw_result(kind, planner.get(data.get("plan_id")))
        self.planning_drawn = True
        draw.set_rollout_aside(self.client.scene, True)
        record = planner.get(data.get("plan_id"))   # none for a CEM iteration
        if record is not None:
            self.show_preset(record.out.preset)

    def draw_population(self, data: dict) -> None:
        """A CEM iteration: its population, the elites blue, a little higher each iteration."""
        pop, i, elites = np.asarray(data["population"]), data["iteration"], set(data["elites"])
        segs, cols = [], []
        for k, poses in enumerate(pop):
            pts = np.concatenate([np.asarray(self.ws.start)[None, :2], poses[:, :2]], 0)
            for a, b in zip(pts[:-1], pts[1:]):
                segs.append([[*a, 0.08 + 0.02 * i], [*b, 0.08 + 0.02 * i]])
                cols.append([[30, 120, 255]] * 2 if k in elites else [[170, 170, 170]] * 2)
        if segs:
            self.client.scene.add_line_segments(f"/plan/iter{i}", np.asarray(segs, np.float32),
                                                np.asarray(cols, np.uint8), thickness=0.015)
        self.md_plan.content = f"CEM iteration {i + 1}: best energy {data['best']:.4f} (elites blue)"

    def draw_result(self, kind: str, record) -> None:
        """A ranking's fan (its ends clickable: the candidate's rollout) or a plan's candidates and final path,
        and the energies, sorted."""
        if record is None:
            return
        sc, res = self.client.scene, record.out
        if kind == "rank_done":
            sc.remove_by_name("/fan")
            sc.remove_by_name("/fan_ends")
        else:
            sc.remove_by_name("/plan/final")
        root = "/fan" if kind == "rank_done" else "/plan/cands"
        if kind == "plan_done":
            sc.remove_by_name(root)
        start = np.asarray(res.start)
        knobs = draw.draw_fan(sc, root, start, res.candidates, res.best, knobs=kind == "rank_done")
        planner = self.explorer.planner
        for i, knob in knobs.items():   # click the end of a sample to see its rollout
            self.clickable(knob, lambda i=i, ws=self.ws: planner.rollout_candidate(ws, i))
        if kind == "plan_done" and res.plan is not None:
            pts = np.concatenate([start[None, :2], np.asarray(res.plan.poses)[:, :2]], 0)
            sc.add_spline_catmull_rom("/plan/final", np.concatenate([pts, np.full((len(pts), 1), 0.12)], 1),
                                      thickness=0.07, color=(0, 200, 90), curve_type="catmullrom", tension=0.0)
        es = [c.energy for c in res.candidates]
        fin = [e for e in es if e is not None]
        lo, hi = (min(fin), max(fin)) if fin else (0.0, 1.0)
        order = sorted(range(len(es)), key=lambda i: np.inf if es[i] is None else es[i])
        self.img_energy.image = draw.plot_curve({"energy": ([es[i] if es[i] is not None else hi for i in order],
                                                            (200, 60, 40), lo, hi)},
                                                title="energy of each candidate, sorted (low = best)")
        self.md_plan.content = (f"{res.message}  \nbest #{res.best} (gold), energy "
                                f"{es[res.best] if es[res.best] is not None else 'inf'}; "
                                f"green = low, red = high, grey = violates")

    def draw_selected(self, data: dict) -> None:
        """The candidate the page's ranking table selected: amber, over the fan, with a ring at its end (the
        colour the page's table and minimap give it)."""
        sc = self.client.scene
        sc.remove_by_name("/fan_selected")
        record = self.explorer.planner.get(data["plan_id"])
        if record is None:
            return
        res = record.out
        poses = res.plan.poses if data["index"] == -1 else res.candidates[data["index"]].poses
        pts = np.concatenate([np.asarray(res.start)[None, :2], np.asarray(poses)[:, :2]], 0)
        sc.add_spline_catmull_rom("/fan_selected/path", np.concatenate([pts, np.full((len(pts), 1), 0.14)], 1),
                                  thickness=0.1, color=SELECTED_COLOUR, curve_type="catmullrom", tension=0.0)
        sc.add_icosphere("/fan_selected/end", radius=0.11, color=SELECTED_COLOUR,
                         position=(float(pts[-1, 0]), float(pts[-1, 1]), 0.14))
        self.md_plan.content = f"Selected candidate #{data['index']} (amber), from the page's ranking table."
