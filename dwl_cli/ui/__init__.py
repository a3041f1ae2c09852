"""Terminal screens: text frames and a braille canvas (pure), colours, and raw terminal I/O."""
