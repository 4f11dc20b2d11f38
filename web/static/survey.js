// The participant's survey: one statement per row, the 1-5 anchors as large touch targets.
"use strict";
(() => {
  const token = tokenFromPath();
  const app = document.getElementById("app");
  const base = `/api/participant/${encodeURIComponent(token)}`;
  let showing = null;  // the survey index on screen, so a refresh never wipes answers being given
  let thanked = false;  // the thank-you stays until another survey is due

  function message(title, text, tick) {
    showing = null;
    app.replaceChildren(h("div", { class: "thanks", id: "message" }, tick ? h("div", { class: "tick" }, "✓") : null, h("h1", {}, title), text ? h("p", { class: "muted" }, text) : null));
  }

  function form(data) {
    const inst = data.instrument;
    showing = data.survey_index;
    const items = inst.items.map((item, i) => {
      const name = item.id;
      const choices = inst.anchors.map((anchor, k) =>
        h("label", {}, h("input", { type: "radio", name, value: String(k + 1), "aria-label": `${k + 1} ${anchor}` }), h("span", {}, h("b", {}, String(k + 1)), anchor)),
      );
      const ends = item.left || item.right ? h("div", { class: "ends" }, h("span", {}, item.left || ""), h("span", {}, item.right || "")) : null;
      return h("fieldset", { class: "item", dataset: { item: name } }, h("legend", { class: "statement" }, `${i + 1}. ${item.text || `${item.left} – ${item.right}`}`), h("div", { class: "scale" }, choices), ends);
    });
    const error = h("p", { class: "error", id: "form-error", role: "alert" });
    const submit = h("button", { class: "submit", type: "submit", id: "submit" }, "Send my answers");
    const el = h(
      "form",
      { class: "survey", id: "survey", novalidate: true },
      h("h1", {}, inst.title),
      h("p", { class: "muted" }, `About partner ${data.label}. For each statement, tap how much you agree.`),
      items,
      error,
      submit,
    );
    el.addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const answers = {};
      const missing = [];
      for (const fs of el.querySelectorAll("fieldset.item")) {
        const picked = fs.querySelector("input:checked");
        fs.classList.toggle("missing", !picked);
        if (picked) answers[fs.dataset.item] = Number(picked.value);
        else missing.push(fs);
      }
      if (missing.length) {
        error.textContent = `Please answer every statement (${missing.length} left).`;
        missing[0].scrollIntoView({ behavior: "smooth", block: "center" });
        return;
      }
      submit.disabled = true;
      submit.textContent = "Sending…";
      error.textContent = "";
      try {
        await api("POST", `${base}/survey`, { survey_index: data.survey_index, answers });
        thanked = true;
        message("Thank you!", "Your answers are saved. Please hand the tablet back to the experimenter.", true);
      } catch (err) {
        if (err.status === 409) { thanked = true; message("Thank you!", "These answers were already received.", true); }
        else { error.textContent = `Not sent: ${err.message}. Please try again.`; submit.disabled = false; submit.textContent = "Send my answers"; }
      }
    });
    el.addEventListener("change", (ev) => {
      const fs = ev.target.closest("fieldset");
      if (fs) fs.classList.remove("missing");
      const left = el.querySelectorAll("fieldset.missing").length;
      if (error.textContent) error.textContent = left ? `Please answer every statement (${left} left).` : "";
    });
    app.replaceChildren(el);
  }

  async function load() {
    try {
      const data = await api("GET", `${base}/survey`);
      if (data.survey_index === null) {
        if (showing === null && !thanked) message("Nothing to answer right now", "This page will show the survey when it is time.", false);
        return;
      }
      if (showing !== data.survey_index) { thanked = false; form(data); }
    } catch (err) {
      if (err.status === 403 && /session has ended/.test(err.message)) message("Thank you for taking part", "The session has ended; this link no longer opens anything.", true);
      else message(err.status === 403 ? "This link is not valid" : "Cannot load the survey", err.status === 403 ? "Please ask the experimenter for a new one." : err.message, false);
    }
  }

  const reload = serialized(load);
  reload();
  if (token) liveStream(`${base}/live`, { hello: reload, changed: debounce(reload, 200) });
})();
