"""The MiniLM encoder's WordPiece tokenizer: its own tokenizer.json, read by the `tokenizers` library.

Axis letters: B captions, N token positions.

The file's BertNormalizer (lower case, accents kept as the file says, Chinese characters split), BertPreTokenizer,
WordPiece model and [CLS] ... [SEP] template are used as they are; what the file says about padding and
truncation is replaced by the encoder's rule: no padding, truncation to max_seq_length tokens ([CLS] and [SEP]
included), which is how sentence-transformers calls it (sentence_bert_config.json's max_seq_length).
"""

import json

import numpy as np
from tokenizers import Tokenizer

SPECIAL_TOKENS = ("[CLS]", "[SEP]", "[PAD]", "[UNK]")


def check_vocabulary(tokenizer, cfg, where):
    """Raise naming `where` when the tokenizer's vocabulary is not the one the encoder's embeddings index."""
    size = tokenizer.get_vocab_size(with_added_tokens=True)
    if size != cfg.vocab_size:
        raise ValueError(f"{where}: the tokenizer has {size} tokens, the encoder's word embeddings {cfg.vocab_size} "
                         f"rows; a tokenizer must index exactly the vocabulary of its weights")
    missing = [token for token in SPECIAL_TOKENS if tokenizer.token_to_id(token) is None]
    if missing:
        raise ValueError(f"{where}: the tokenizer lacks the special tokens {missing}; a BERT sentence encoder "
                         f"needs {list(SPECIAL_TOKENS)}")
    if tokenizer.token_to_id("[PAD]") != cfg.pad_id:
        raise ValueError(f"{where}: the tokenizer's [PAD] is id {tokenizer.token_to_id('[PAD]')}, the encoder's "
                         f"pad_id is {cfg.pad_id}; they must agree")


class SentenceTokenizer:
    """Caption strings -> (ids [B, N] int32, mask [B, N] bool), N the longest row's token count."""

    def __init__(self, tokenizer_json, cfg, where="tokenizer.json"):
        """tokenizer_json: the file's text; cfg: the t2mjax.text.minilm.MiniLMConfig it must fit."""
        try:
            self.tokenizer = Tokenizer.from_str(tokenizer_json)
        except Exception as error:  # the tokenizers library raises its own Exception subclass for any bad file
            raise ValueError(f"{where}: not a tokenizers JSON file ({str(error).splitlines()[0]})") from None
        check_vocabulary(self.tokenizer, cfg, where)
        self.cfg = cfg
        self.tokenizer.no_padding()
        self.tokenizer.enable_truncation(cfg.max_seq_length)

    @classmethod
    def from_meta(cls, meta, cfg, where):
        """The tokenizer a minilm component keeps in its meta["tokenizer"] (the tokenizer.json object)."""
        if not isinstance(meta.get("tokenizer"), dict):
            raise ValueError(f"{where}: meta['tokenizer'] must hold the tokenizer.json object")
        return cls(json.dumps(meta["tokenizer"]), cfg, f"{where}: meta['tokenizer']")

    def ids(self, text):
        """The token ids of one caption, [CLS] and [SEP] included."""
        return self.tokenizer.encode(text).ids

    def tokenize(self, captions):
        rows = [encoding.ids for encoding in self.tokenizer.encode_batch(list(captions))]
        width = max((len(row) for row in rows), default=0)
        ids_BN = np.full((len(rows), width), self.cfg.pad_id, np.int32)
        mask_BN = np.zeros((len(rows), width), bool)
        for index, row in enumerate(rows):
            ids_BN[index, :len(row)] = row
            mask_BN[index, :len(row)] = True
        return ids_BN, mask_BN
