// The leader's instruction view on the board's tablet: the task's start and end poses in the
// arena, with the coloured walls as in the paper.
"use strict";
(() => {
  const token = tokenFromPath();
  const app = document.getElementById("app");
  const base = `/api/participant/${encodeURIComponent(token)}`;
  const WORDS = { left: "Move the table to your LEFT", right: "Move the table to your RIGHT", cw: "Turn the table CLOCKWISE", ccw: "Turn the table COUNTER-CLOCKWISE" };

  async function load() {
    try {
      const data = await api("GET", `${base}/instructions`);
      const t = data.trial;
      if (!t) {
        app.replaceChildren(h("div", { class: "thanks", id: "message" }, h("h1", {}, "Please wait"), h("p", { class: "muted" }, "The next task appears here.")));
        return;
      }
      app.replaceChildren(
        h("p", { class: "muted", id: "partner" }, `${t.practice ? "Practice with" : "Working with"} partner ${t.label}${t.repetition ? ` · trial ${t.repetition}` : ""}${t.status === "running" ? " · now" : " · next"}`),
        h("div", { class: "instruction", id: "instruction" }, t.task === "competency" ? "Line the table up with the tape" : WORDS[t.direction] || `${t.task} ${t.direction}`),
        h("div", { class: "tablet" }, h("figure", { id: "start" }, h("figcaption", {}, "Start"), taskDiagram(t, "start")), h("figure", { id: "end" }, h("figcaption", {}, "End"), taskDiagram(t, "end"))),
        data.operating ? h("div", { class: "operating", id: "operating" }, h("h2", {}, `How to work with partner ${t.label}`), h("p", {}, h("strong", {}, t.task === "rotation" ? "Turning: " : "Moving: "), t.task === "rotation" ? data.operating.rotate : data.operating.translate)) : null,
      );
    } catch (err) {
      app.replaceChildren(h("div", { class: "thanks" }, h("h1", {}, err.status === 403 ? "This link is not valid" : "Cannot load the task"), h("p", { class: "muted" }, err.message)));
    }
  }

  const reload = serialized(load);
  reload();
  if (token) liveStream(`${base}/live`, { hello: reload, changed: debounce(reload, 200) });
})();
