// Render the site's equations with the KaTeX bundled beside this file (no CDN: the site works offline).
// Pages: pymdownx.arithmatex (generic) wraps $...$ and $$...$$ in .arithmatex; notebooks: their $...$ text.
function renderMath(root) {
  renderMathInElement(root, {
    delimiters: [
      { left: "$$", right: "$$", display: true },
      { left: "\\[", right: "\\]", display: true },
      { left: "\\(", right: "\\)", display: false },
      { left: "$", right: "$", display: false },
    ],
    ignoredClasses: ["highlight", "highlighttable"],  // code blocks keep their dollars
    throwOnError: false,
  });
}
if (typeof document$ !== "undefined") {
  document$.subscribe(({ body }) => renderMath(body));  // Material's instant navigation
} else {
  document.addEventListener("DOMContentLoaded", () => renderMath(document.body));
}
