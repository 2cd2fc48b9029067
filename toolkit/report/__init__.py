"""How a comparison is shown: its Markdown report (:mod:`.markdown`) and its PNG figures (:mod:`.figures`)."""
